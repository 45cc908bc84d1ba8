"""The commit protocol of a (table, shard): temp file, fsync, rename, then a marker written last.

A shard counts as done only if its marker exists, names the current fingerprint, and every file it lists
still has the recorded size and sha256. Readers go through `read_committed`, so a truncated, bit-flipped
or unmarked file is never read. On object storage (no rename) the marker object alone is the commit.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import time
from dataclasses import dataclass
from typing import Any

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from oval.paths import filesystem_for

MARKER_VERSION = 1


def shard_name(shard_id: int) -> str:
    return f"shard-{shard_id:05d}"


def schema_hash(schema: pa.Schema) -> str:
    return hashlib.sha256(schema.serialize().to_pybytes()).hexdigest()[:16]


class ShardCorrupt(Exception):
    """A committed shard no longer matches its marker."""


@dataclass(frozen=True)
class RunStore:
    """A run directory on any pyarrow filesystem (local disk or object storage)."""

    fs: pafs.FileSystem
    root: str

    @classmethod
    def open(cls, uri: str) -> RunStore:
        fs, path = filesystem_for(uri)
        fs.create_dir(path, recursive=True)
        return cls(fs, path.rstrip("/"))

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    def path(self, *parts: str) -> str:
        return "/".join([self.root, *parts])

    def exists(self, rel: str) -> bool:
        return self.fs.get_file_info(self.path(rel)).type == pafs.FileType.File

    def read_bytes(self, rel: str) -> bytes:
        with self.fs.open_input_stream(self.path(rel)) as f:
            return f.read()

    def write_bytes_atomic(self, rel: str, data: bytes) -> None:
        """Write so that `rel` holds either its old content or all of `data`, never a prefix."""
        target = self.path(rel)
        parent = target.rsplit("/", 1)[0]
        self.fs.create_dir(parent, recursive=True)
        if not self.is_local:
            with self.fs.open_output_stream(target) as f:  # a PUT is atomic on object stores
                f.write(data)
            return
        # Dot-prefixed: a temp file left by a killed worker stays invisible to pyarrow's discovery and globs.
        tmp = f"{parent}/.{target.rsplit('/', 1)[1]}.tmp-{os.getpid()}"
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        dir_fd = os.open(parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)

    def remove(self, rel: str) -> None:
        if self.exists(rel):
            self.fs.delete_file(self.path(rel))

    def list_dir(self, rel: str) -> list[str]:
        selector = pafs.FileSelector(self.path(rel), allow_not_found=True)
        return sorted(info.base_name for info in self.fs.get_file_info(selector))

    def read_json(self, rel: str) -> dict[str, Any] | None:
        if not self.exists(rel):
            return None
        try:
            return json.loads(self.read_bytes(rel))
        except (json.JSONDecodeError, UnicodeDecodeError):
            return None


def encode_parquet(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    # Page checksums make a bit flip fail loudly on read instead of decoding garbage.
    pq.write_table(table, sink, compression="zstd", write_page_checksum=True)
    return sink.getvalue()


def _file_entry(rel: str, data: bytes, table: pa.Table) -> dict[str, Any]:
    return {
        "path": rel,
        "rows": table.num_rows,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
        "schema_hash": schema_hash(table.schema),
    }


def marker_path(table_name: str, shard_id: int) -> str:
    # The leading underscore keeps markers out of pyarrow's directory discovery and of '*.parquet' globs.
    return f"{table_name}/_{shard_name(shard_id)}.done.json"


def commit_shard(
    store: RunStore,
    table_name: str,
    shard_id: int,
    fingerprint: str,
    tables: dict[str, pa.Table | bytes],
    stats: dict[str, Any],
    provenance: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Commit several files of one (stage, shard) under one marker, written last.

    `tables` maps a relative path (e.g. 'objects/shard-00003.parquet') to its content. `provenance` holds
    what the shard was computed from (the sha256 of each input shard, the versions it was merged from).
    """
    store.remove(marker_path(table_name, shard_id))  # an old marker must never vouch for new bytes
    files = {}
    for rel, content in tables.items():
        if isinstance(content, bytes):  # a text file (e.g. JSONL) committed beside the Parquet files
            store.write_bytes_atomic(rel, content)
            files[rel] = {
                "path": rel,
                "rows": content.count(b"\n"),
                "bytes": len(content),
                "sha256": hashlib.sha256(content).hexdigest(),
                "schema_hash": None,
            }
            continue
        data = encode_parquet(content)
        store.write_bytes_atomic(rel, data)
        files[rel] = _file_entry(rel, data, content)
    marker = {
        "version": MARKER_VERSION,
        "table": table_name,
        "shard_id": shard_id,
        "fingerprint": fingerprint,
        "files": files,
        "stats": stats,
        **(provenance or {}),
        "committed_at": time.time(),
    }
    store.write_bytes_atomic(marker_path(table_name, shard_id), json.dumps(marker, indent=1).encode())
    return marker


def read_marker(store: RunStore, table_name: str, shard_id: int) -> dict[str, Any] | None:
    return store.read_json(marker_path(table_name, shard_id))


def check_files(store: RunStore, marker: dict[str, Any], deep: bool = True) -> str | None:
    """Why the files a marker lists no longer match it (None when they all do). sha256 only when `deep`."""
    for rel, entry in marker["files"].items():
        info = store.fs.get_file_info(store.path(rel))
        if info.type != pafs.FileType.File:
            return f"{rel} is missing"
        if info.size != entry["bytes"]:
            return f"{rel} has {info.size} bytes, its marker says {entry['bytes']} (truncated or rewritten)"
        if deep and hashlib.sha256(store.read_bytes(rel)).hexdigest() != entry["sha256"]:
            return f"{rel} does not match its sha256 (corrupt on disk)"
    return None


def is_committed(store: RunStore, table_name: str, shard_id: int, fingerprint: str, deep: bool = True) -> bool:
    """True if the shard has a marker for `fingerprint` and its files match (sha256 when `deep`)."""
    marker = read_marker(store, table_name, shard_id)
    if marker is None or marker.get("fingerprint") != fingerprint or marker.get("version") != MARKER_VERSION:
        return False
    return check_files(store, marker, deep) is None


def data_file(table_name: str, shard_id: int) -> str:
    return f"{table_name}/{shard_name(shard_id)}.parquet"


def data_sha(marker: dict[str, Any]) -> str:
    """The sha256 of a marker's main data file: the identity of that shard's content."""
    return marker["files"][data_file(marker["table"], marker["shard_id"])]["sha256"]


def failure_path(table_name: str, shard_id: int) -> str:
    return f"{table_name}/_{shard_name(shard_id)}.failed.json"


def record_failure(store: RunStore, table_name: str, shard_id: int, fingerprint: str, error: str) -> None:
    """Note that a whole (stage, shard) failed; it stays uncommitted and the next run tries it again."""
    payload = {"table": table_name, "shard_id": shard_id, "fingerprint": fingerprint, "error": error}
    store.write_bytes_atomic(failure_path(table_name, shard_id), json.dumps({**payload, "at": time.time()}).encode())


def read_failure(store: RunStore, table_name: str, shard_id: int) -> dict[str, Any] | None:
    return store.read_json(failure_path(table_name, shard_id))


def remove_temp_files(store: RunStore) -> int:
    """Delete the temp files that killed writers left behind (dot-prefixed, never read). Returns how many."""
    if not store.is_local:
        return 0
    removed = 0
    for dirpath, _, names in os.walk(store.root):
        for name in names:
            if name.startswith(".") and ".tmp-" in name:
                os.remove(os.path.join(dirpath, name))
                removed += 1
    return removed


def read_committed(store: RunStore, rel: str, marker: dict[str, Any]) -> pa.Table:
    """Read one file of a committed shard, verifying it against its marker first."""
    entry = marker["files"].get(rel)
    if entry is None:
        raise ShardCorrupt(f"{store.path(rel)}: not listed in its marker")
    data = store.read_bytes(rel)
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise ShardCorrupt(f"{store.path(rel)}: sha256 does not match its marker (file changed or corrupt)")
    table = pq.read_table(pa.BufferReader(data), page_checksum_verification=True)
    if table.num_rows != entry["rows"]:
        raise ShardCorrupt(f"{store.path(rel)}: {table.num_rows} rows, marker says {entry['rows']}")
    return table
