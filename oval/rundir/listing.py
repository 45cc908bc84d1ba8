"""Folders of a run directory, each listed once: names, sizes and a change stamp per file, without reads.

On object storage every GET and HEAD is a round trip, and a run has ~20 objects per shard (40k shards at
paper scale), so the driver's questions (which markers exist, which changed since the last run, do the
files still have the sizes their markers name) are answered from listings: one paginated LIST per folder.

The stamp says whether a file changed: on S3 it is the ETag, which for a single-part PUT (every file OVAL
writes below 5 MB) is the MD5 of the object's bytes, so it is also a content check; elsewhere it is the
modification time in nanoseconds.
"""

from __future__ import annotations

import os
import stat
import threading
from collections.abc import Iterator
from typing import NamedTuple

from oval.paths import s3_client
from oval.rundir.store import RunStore

REGULAR_MASK, REGULAR = stat.S_IFMT(0o177777), stat.S_IFREG


class Listed(NamedTuple):  # a tuple: a paper-scale run's folders hold ~365k of them
    size: int
    stamp: str  # S3: the ETag without quotes; elsewhere: the mtime in ns

    @property
    def md5(self) -> str | None:
        """The MD5 of the bytes when the store vouches for it (an S3 ETag of a single-part upload)."""
        if len(self.stamp) == 32 and "-" not in self.stamp:
            return self.stamp
        return None


class Listing:
    """A snapshot of folder listings, safe to share between threads; `forget` after changing a folder."""

    def __init__(self, store: RunStore) -> None:
        self.store = store
        self.s3 = store.is_s3
        self.lists = 0  # folders listed (each is one paginated LIST on object storage)
        self._folders: dict[str, dict[str, Listed]] = {}
        self._lock = threading.Lock()

    def folder(self, rel: str) -> dict[str, Listed]:
        """The files directly in `rel` (base name -> Listed); {} when it does not exist."""
        with self._lock:  # one listing per folder even when many threads ask at once
            if rel not in self._folders:
                self._folders[rel] = self._list_s3(rel) if self.s3 else self._list(rel)
                self.lists += 1
            return self._folders[rel]

    def lines(self, rel: str) -> str:
        """`"\n{rel}/{name} {size} {stamp}"` for every file in `rel`, by name: the folder's state as one string.
        A local folder not yet in the snapshot is read with one listing (`_files`), without a snapshot entry per file
        (what the run state of a compacted run needs, ~160k files at paper scale, and nothing else)."""
        with self._lock:
            cached = self._folders.get(rel)
        if cached is None and self.store.is_local:  # one pass: at paper scale ~365k files, 1 µs each counts
            return "".join([f"\n{rel}/{name} {st.st_size} {st.st_mtime_ns}" for name, st in self._files(rel)])
        return "".join([f"\n{rel}/{name} {size} {stamp}" for name, (size, stamp) in sorted(self.folder(rel).items())])

    def listed(self, rel: str) -> bool:
        """Whether `rel` has been listed in this snapshot (and not forgotten since)."""
        with self._lock:
            return rel in self._folders

    def file(self, rel: str) -> Listed | None:
        folder, _, name = rel.rpartition("/")
        return self.folder(folder).get(name)

    def drop(self, rel: str) -> None:
        """Forget one file (it was just removed), keeping the rest of its folder's listing."""
        folder, _, name = rel.rpartition("/")
        with self._lock:
            self._folders.get(folder, {}).pop(name, None)

    def forget(self, rel: str) -> None:
        """List `rel` again on the next question (its files may have changed)."""
        with self._lock:
            self._folders.pop(rel, None)

    def _list(self, rel: str) -> dict[str, Listed]:
        if self.store.is_local:
            return self._list_local(rel)
        out = {}
        for info in self.store.list_files(rel):
            out[info.base_name] = Listed(info.size, str(info.mtime_ns))
        return out

    def _list_local(self, rel: str) -> dict[str, Listed]:
        return {name: Listed(st.st_size, str(st.st_mtime_ns)) for name, st in self._files(rel)}

    def _files(self, rel: str) -> Iterator[tuple[str, os.stat_result]]:
        """(name, stat) of the files in a local folder, by name; none when it does not exist. The same names,
        sizes and mtimes as pyarrow's listing: the names from one `listdir`, each file's stat relative to the
        folder's descriptor (no path lookup per file), half the time of `scandir`'s stats at 40k shards, where
        listing a run's folders was most of a report's cost."""
        path = self.store.path(rel)
        try:
            names = sorted(os.listdir(path))
            folder = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        except (FileNotFoundError, NotADirectoryError):
            return
        try:
            lookup = os.stat
            for name in names:
                try:
                    st = lookup(name, dir_fd=folder)  # follows a link, as a listing's file sizes do
                except FileNotFoundError:  # removed since the listing, or a link to nothing: not a file now
                    continue
                if st.st_mode & REGULAR_MASK == REGULAR:  # stat.S_ISREG, without a call per file
                    yield name, st
        finally:
            os.close(folder)

    def _list_s3(self, rel: str) -> dict[str, Listed]:
        bucket, _, prefix = self.store.path(rel).partition("/")
        prefix = prefix.rstrip("/") + "/"
        out = {}
        pages = s3_client().get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix, Delimiter="/")
        try:
            for page in pages:
                for obj in page.get("Contents", []):
                    name = obj["Key"][len(prefix) :]
                    if name:  # not the folder's own "directory" object
                        out[name] = Listed(int(obj["Size"]), obj["ETag"].strip('"'))
        except Exception as exc:  # botocore raises its own kinds; the callers handle OSError
            raise OSError(f"s3://{bucket}/{prefix}: cannot list ({exc})") from exc
        return out


__all__ = ["Listed", "Listing"]
