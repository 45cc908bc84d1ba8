"""A dataset root on any pyarrow filesystem: local paths, file://, s3://, gs://, hdfs:// ...

Readers list and read through this, so a cluster reads the same layout from object storage that a
workstation reads from disk. Every relative path a reader builds from an index is checked to stay inside
the root (no '..', no absolute paths).

A local root is listed by walking it (`os.scandir`), not by pyarrow's listing, for what only a disk has:
links. A link to a folder is followed, as pyarrow follows it, but a path that leads back to a folder it is
inside of (a loop through a link, such as `latest -> .`) is an error naming it: pyarrow follows a loop until
the system refuses the path (about 40 levels), listing every image below it that many times under different
names. A link whose target is gone is listed, so the stage that reads it fails that one image as `unreadable`
(pyarrow leaves it out, and the image is missing from the run without a trace). FIFOs, sockets and devices are
not listed: reading one could block. A file name that is not UTF-8 (an old archive's Latin-1, say) is an error
naming it: the tables store paths as UTF-8 text, so such an image could be neither stored nor named.
One folder or one file reached under two names (a link beside its target, two links to one folder) is an
error naming both: pyarrow lists both, and each copy would be labelled as another image.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass

import pyarrow.fs as pafs

from oval.datasets.base import DatasetError
from oval.paths import UnsafePath, filesystem_for


def _is_utf8(name: str) -> bool:
    """Whether a name from the disk is UTF-8: Python decodes other bytes to lone surrogates."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _escaped(name: str) -> str:
    """`name` with its undecodable bytes shown as \\xNN."""
    return os.fsencode(name).decode("utf-8", "backslashreplace")


@dataclass(frozen=True)
class DataRoot:
    fs: pafs.FileSystem
    base: str  # the root inside `fs`, without a trailing slash
    uri: str  # what the user gave

    @classmethod
    def open(cls, root: str) -> DataRoot:
        fs, base = filesystem_for(root)
        return cls(fs, base.rstrip("/") or "/", root)

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    def _path(self, rel: str) -> str:
        if rel.startswith("/") or ".." in rel.split("/") or "\\" in rel:
            raise UnsafePath(f"{rel!r} must be a relative path inside {self.uri}")
        return f"{self.base}/{rel}" if rel else self.base

    def kind(self, rel: str = "") -> pafs.FileType:
        return self.fs.get_file_info(self._path(rel)).type

    def is_dir(self, rel: str = "") -> bool:
        return self.kind(rel) == pafs.FileType.Directory

    def is_file(self, rel: str) -> bool:
        return self.kind(rel) == pafs.FileType.File

    def list_files(self, rel: str = "", recursive: bool = True) -> list[str]:
        """Files under `rel`, as sorted paths relative to the root (a missing folder has none)."""
        if self.is_local:
            return sorted(self._walk(rel, recursive))
        selector = pafs.FileSelector(self._path(rel), recursive=recursive, allow_not_found=True)
        prefix = self.base + "/"
        out = [
            info.path[len(prefix) :] if info.path.startswith(prefix) else info.path
            for info in self.fs.get_file_info(selector)
            if info.type == pafs.FileType.File
        ]
        # The substring tests pass over an ordinary key in a fraction of the time the split takes (1.3M keys).
        unreadable = [
            name
            for name in out
            if ("//" in name or "/." in name or name.startswith((".", "/")) or name.endswith("/"))
            and {"", ".", ".."} & set(name.split("/"))
        ]
        if unreadable:
            self._refuse_keys(sorted(unreadable))
        return sorted(out)

    def _refuse_keys(self, keys: list[str]) -> None:
        """A DatasetError naming object keys (up to five) that pyarrow's filesystems cannot open: one with an
        empty path component (a doubled '/', as an upload script that joins 'prefix/' and '/name' makes) or a
        '.' or '..' component lists, but reading it fails, so its image could never be labelled."""
        shown = ", ".join(self._shown(k) for k in keys[:5])
        more = f" and {len(keys) - 5} more" if len(keys) > 5 else ""
        parts = keys[0].split("/")
        example = ""
        if ".." not in parts:  # the same key without its empty and '.' components
            fixed = "/".join(p for p in parts if p not in ("", "."))
            example = f" (for example `aws s3 mv '{self._shown(keys[0])}' '{self._shown(fixed)}'`)"
        raise DatasetError(
            f"{shown}{more}: object keys with an empty, '.' or '..' path component (such as a doubled '/'), which "
            f"the storage client lists but cannot read; rename them{example}"
        )

    def _walk(self, rel: str, recursive: bool) -> list[str]:
        """The files below the local folder `rel` (module docstring: links, loops, special files)."""
        top = self._path(rel)
        try:
            info = os.stat(top)
        except FileNotFoundError:
            return []
        if not stat.S_ISDIR(info.st_mode):
            raise DatasetError(f"{self._shown(rel)}: not a folder")
        out: list[str] = []
        not_utf8: list[str] = []
        folders = {(info.st_dev, info.st_ino): rel}  # every folder listed, by (device, inode): reached once
        real_folders = {os.path.realpath(top): rel}  # the same folders by real path, to find a link's target
        file_links: list[tuple[str, str]] = []  # (listed name, link path) of every link to a file
        # Each folder to list carries the (device, inode) of itself and of every folder above it up to `rel`:
        # the folder a link leads to is a loop exactly when it is one of those.
        pending = [(top, rel, frozenset({(info.st_dev, info.st_ino)}), os.path.realpath(top))]
        while pending:
            folder, folder_rel, above, real = pending.pop()
            try:
                entries = list(os.scandir(folder))
            except OSError as exc:
                raise DatasetError(
                    f"{self._shown(folder_rel)}: cannot list this folder ({exc.strerror or exc})"
                ) from exc
            for entry in entries:
                name = f"{folder_rel}/{entry.name}" if folder_rel else entry.name
                if not entry.name.isascii() and not _is_utf8(entry.name):
                    not_utf8.append(name)
                    continue
                if entry.is_file():  # a link to a file too: it is read through, as pyarrow's listing does
                    out.append(name)
                    if entry.is_symlink():
                        file_links.append((name, entry.path))
                elif entry.is_dir():
                    if not recursive:
                        continue
                    target = entry.stat()
                    key = (target.st_dev, target.st_ino)
                    if key in above:
                        raise DatasetError(
                            f"{self._shown(name)}: leads back to {os.path.realpath(entry.path)}, a folder it is "
                            "inside of (a loop through a link), so listing it would list the same images again "
                            "under ever longer paths; remove the link, or give a root that does not hold it"
                        )
                    if key in folders:
                        first, second = sorted([folders[key], name])
                        raise DatasetError(
                            f"{self._shown(first)} and {self._shown(second)} are one folder (reached through a "
                            "link), so each of its images would be listed twice, under both paths, and labelled as "
                            "two images; remove the link, or give a root that holds the folder once"
                        )
                    folders[key] = name
                    entry_real = os.path.realpath(entry.path) if entry.is_symlink() else os.path.join(real, entry.name)
                    real_folders[entry_real] = name
                    pending.append((entry.path, name, above | {key}, entry_real))
                elif entry.is_symlink() and not os.path.exists(entry.path):
                    out.append(name)  # a link whose target is gone: the stage that reads it fails that image
        if file_links:
            self._refuse_linked_twice(out, file_links, real_folders)
        if not_utf8:
            shown = ", ".join(self._shown(_escaped(n)) for n in sorted(not_utf8)[:5])
            more = f" and {len(not_utf8) - 5} more" if len(not_utf8) > 5 else ""
            them = "it" if len(not_utf8) == 1 else "them"
            raise DatasetError(
                f"{shown}{more}: not a UTF-8 file name, which OVAL's tables cannot store; rename {them} (for "
                f"example `convmv -r -f latin1 -t utf8 --notest {self._shown(rel)}`)"
            )
        return out

    def _refuse_linked_twice(
        self, out: list[str], file_links: list[tuple[str, str]], real_folders: dict[str, str]
    ) -> None:
        """A DatasetError naming the files listed under two names through a link (up to five), if any.

        A link's target is found among the listed files by its real folder: the name it has there may run
        through links to folders, or the target may be another link's too."""
        listed = set(out)
        names: dict[str, list[str]] = {}  # a linked file's real path -> its names in the listing
        for name, path in file_links:
            real = os.path.realpath(path)
            group = names.setdefault(real, [])
            folder, base = os.path.split(real)
            at = real_folders.get(folder)
            if at is not None:  # the target's folder is listed: the target is, under this name
                there = f"{at}/{base}" if at else base
                if there in listed and there not in group:
                    group.append(there)
            group.append(name)
        twice = sorted(sorted(n) for n in names.values() if len(n) > 1)
        if twice:
            shown = "; ".join(" and ".join(self._shown(n) for n in group) for group in twice[:5])
            more = f" and {len(twice) - 5} more" if len(twice) > 5 else ""
            raise DatasetError(
                f"{shown}{more}: the same file under two names (through a link), and each copy would be "
                "labelled as another image; remove the link, or give a root that holds each image once"
            )

    def _shown(self, rel: str) -> str:
        """`rel` as the user would name it: under the root they gave."""
        return f"{self.uri.rstrip('/')}/{rel}" if rel else self.uri

    def list_dirs(self, rel: str = "") -> list[str]:
        selector = pafs.FileSelector(self._path(rel), recursive=False, allow_not_found=True)
        return sorted(
            info.base_name for info in self.fs.get_file_info(selector) if info.type == pafs.FileType.Directory
        )

    def read_bytes(
        self, rel: str, offset: int | None = None, length: int | None = None, limit: int | None = None
    ) -> bytes:
        """The file's bytes, or `length` bytes from `offset` (a frame inside a container file)."""
        with self.fs.open_input_file(self._path(rel)) as f:
            if offset is not None:
                f.seek(offset)
                return f.read(length)
            return f.read(limit) if limit is not None else f.read()

    def size(self, rel: str) -> int:
        return self.fs.get_file_info(self._path(rel)).size


__all__ = ["DataRoot"]
