"""Verified reads for reports: each file's sha256 checked against its marker, hashed once per change.

Reports read a run's files through DuckDB, which trusts whatever bytes it finds. So before a report reads a
shard, every file of it is hashed and compared with its marker. Hashing 40k shards on every report would
cost minutes, so a verified file is remembered in `R/_commits/verified.json` by (path, size, stamp: the
mtime, or on S3 the ETag): the next report rehashes only files whose size or stamp changed since. A file
rewritten with its size and mtime both forged back is beyond this cache; `oval status --verify` always
rehashes everything.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

from oval.rundir.commit import ShardCorrupt, sha_problem, size_problem
from oval.rundir.layout import VERIFIED_FILE
from oval.rundir.listing import Listed, Listing
from oval.rundir.marker import FileEntry, Marker
from oval.rundir.store import RunStore


class VerifyCache:
    def __init__(self, store: RunStore) -> None:
        self.store = store
        self.hashed = 0  # files hashed by this cache (the cost the cache exists to avoid)
        self._dirty = False
        try:
            data = store.read_json(VERIFIED_FILE)
        except ValueError:
            data = None  # a torn cache only costs a rehash
        self._known: dict[str, list[Any]] = data if isinstance(data, dict) else {}

    def check(self, marker: Marker, listing: Listing | None = None) -> str | None:
        """Why a file of `marker` does not match it (None when all do), hashing only what changed. With a
        `listing`, sizes and stamps come from it instead of one request per file."""
        return self.check_files(marker.files, listing)

    def check_files(self, files: dict[str, FileEntry], listing: Listing | None = None) -> str | None:
        """`check` for any record of files (a marker's, or the compaction's)."""
        for rel, entry in files.items():
            info = listing.file(rel) if listing is not None else self.store.info(rel)
            problem = size_problem(rel, info, entry)
            if problem:
                return problem
            stamp = [info.size, info.stamp if isinstance(info, Listed) else str(info.mtime_ns), entry.sha256]
            if self._known.get(rel) == stamp:
                continue
            if not self._hash_matches(rel, entry.sha256):
                self._known.pop(rel, None)
                return sha_problem(rel)
            self._known[rel] = stamp
            self._dirty = True
        return None

    def _hash_matches(self, rel: str, sha256: str) -> bool:
        if self.store.is_local:
            self.hashed += 1
            # Streamed: a compacted file is hundreds of MB, and the driver that checks it holds nothing else.
            with open(self.store.path(rel), "rb") as handle:
                return hashlib.file_digest(handle, "sha256").hexdigest() == sha256
        try:  # a remote object is downloaded once: the verified bytes become its local copy for the readers
            self.local_copy(rel, sha256)
        except ShardCorrupt:
            return False
        return True

    def local_copy(self, rel: str, sha256: str) -> str:
        """A local file with the verified bytes of remote object `rel`, for readers (DuckDB) that cannot
        reach object storage themselves. Content-addressed by sha256 in `cache_dir()`, so each version is
        downloaded and hashed once, and a copy can never hold other bytes than its name says."""
        path = os.path.join(cache_dir(), sha256[:2], f"{sha256}.parquet")
        if os.path.exists(path):
            return path
        data = self.store.read_bytes(rel)
        self.hashed += 1
        if hashlib.sha256(data).hexdigest() != sha256:
            raise ShardCorrupt(f"{self.store.path(rel)}: {sha_problem(rel)}")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path}.tmp-{os.getpid()}"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
        return path

    def save(self) -> None:
        """Keep what was verified for the next report; a read-only run directory just is not cached."""
        if not self._dirty:
            return
        try:
            self.store.write_bytes_atomic(VERIFIED_FILE, json.dumps(self._known).encode())
        except OSError:
            pass
        self._dirty = False


def cache_dir() -> str:
    """Where verified copies of remote shards are kept for reports: `$OVAL_CACHE`, else ~/.cache/oval."""
    return os.path.join(os.environ.get("OVAL_CACHE") or os.path.expanduser("~/.cache/oval"), "verified")


__all__ = ["VerifyCache", "cache_dir"]
