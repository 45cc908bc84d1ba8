"""A dataset root on any pyarrow filesystem: local paths, file://, s3://, gs://, hdfs:// ...

Readers list and read through this, so a cluster reads the same layout from object storage that a
workstation reads from disk. Every relative path a reader builds from an index is checked to stay inside
the root (no '..', no absolute paths).
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow.fs as pafs

from oval.paths import UnsafePath, filesystem_for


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
        """Files under `rel`, as sorted paths relative to the root."""
        selector = pafs.FileSelector(self._path(rel), recursive=recursive, allow_not_found=True)
        prefix = self.base + "/"
        out = [
            info.path[len(prefix) :] if info.path.startswith(prefix) else info.path
            for info in self.fs.get_file_info(selector)
            if info.type == pafs.FileType.File
        ]
        return sorted(out)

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
