"""The commit protocol of a (table, shard): files first (temp file, fsync, rename), then a marker, last.

A shard counts as committed only if its marker parses, names the current fingerprint, and every file it
lists still has the recorded size (and, when checked deeply, sha256). Readers go through `read_committed`,
so a truncated, bit-flipped or unmarked file is never read. On object storage (no rename) each PUT is
atomic and the marker object, written last, is the commit.
"""

from __future__ import annotations

import hashlib
import io
import os
import time
from collections.abc import Iterable, Sequence
from typing import Any

import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq
from pydantic import ValidationError

from oval.rundir.fence import check_epoch
from oval.rundir.layout import COMMITS, data_file, failure_file, marker_file, marker_shard
from oval.rundir.listing import Listed, Listing
from oval.rundir.marker import MARKER_VERSION, Failure, FileEntry, Marker, why_invalid
from oval.rundir.store import RunStore


class ShardCorrupt(Exception):
    """A committed shard no longer matches its marker, or its marker is unreadable."""


class BadMarker(ShardCorrupt):
    """A marker file that is not a marker: torn, not JSON, or JSON of the wrong shape."""


def schema_hash(schema: pa.Schema) -> str:
    return hashlib.sha256(schema.serialize().to_pybytes()).hexdigest()[:16]


# Below this much Arrow memory a table is written with snappy, above it with zstd. zstd costs a fixed ~40 us
# per column chunk to read and write, which dominates a small shard (a paper-scale annotations shard of 263
# rows: 1.4 ms to read with zstd, 0.55 with snappy, for 18% more bytes); a bulky one (masks, a mixture's
# prompts) is 30-45% smaller with zstd at about the same speed.
ZSTD_FROM_BYTES = 1 << 20


def encode_parquet(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    compression = "zstd" if table.nbytes >= ZSTD_FROM_BYTES else "snappy"
    # Page checksums make a bit flip fail loudly on read instead of decoding garbage.
    pq.write_table(table, sink, compression=compression, write_page_checksum=True)
    return sink.getvalue()


def commit_shard(
    store: RunStore,
    table: str,
    shard_id: int,
    fingerprint: str,
    files: dict[str, pa.Table | bytes],
    stats: dict[str, Any],
    inputs: dict[str, str] | None = None,
    lineage: list[str] | None = None,
    epoch: int | None = None,
    replaces: bool = True,
    fence: bool = True,
) -> Marker:
    """Commit several files of one (table, shard) under one marker, written last.

    `files` maps a relative path (e.g. 'objects/shard-00003.parquet') to a table (written as Parquet) or to
    bytes (a text file such as JSONL). `inputs` holds the sha256 of each input shard, `lineage` the versions
    a merge replaced. With `epoch`, a worker whose driver was superseded writes nothing (`Fenced`).
    `replaces=False` says the caller knows (from a listing) that there is no marker to remove first;
    `fence=False` records `epoch` without checking it (a driver committing under its own lock).
    """
    if fence:
        check_epoch(store, epoch)
    if replaces:
        store.remove(marker_file(table, shard_id))  # an old marker must never vouch for new bytes
    entries = {}
    for rel, content in files.items():
        if isinstance(content, bytes):
            data, rows, schema = content, content.count(b"\n"), None
        else:
            data, rows, schema = encode_parquet(content), content.num_rows, schema_hash(content.schema)
        store.write_bytes_atomic(rel, data)
        entries[rel] = FileEntry(
            path=rel,
            rows=rows,
            bytes=len(data),
            sha256=hashlib.sha256(data).hexdigest(),
            md5=hashlib.md5(data, usedforsecurity=False).hexdigest(),
            schema_hash=schema,
        )
    marker = Marker(
        version=MARKER_VERSION,
        table=table,
        shard_id=shard_id,
        fingerprint=fingerprint,
        files=entries,
        stats=stats,
        inputs=inputs or {},
        lineage=lineage or [],
        epoch=epoch,
        committed_at=time.time(),
    )
    if fence:
        check_epoch(store, epoch)
    store.write_bytes_atomic(marker_file(table, shard_id), marker_bytes(marker))
    return marker


def marker_bytes(marker: Marker) -> bytes:
    """A marker's file content (deterministic: the same marker is always the same bytes, and ETag)."""
    return marker.model_dump_json(indent=1).encode()


def parse_marker(store: RunStore, rel: str) -> Marker | None:
    """The marker at `rel`; None when there is none; `BadMarker` (naming the file and why) when unreadable."""
    try:
        data = store.read_json(rel)
    except ValueError as exc:
        raise BadMarker(f"{exc}") from exc
    return None if data is None else validate_marker(store, rel, data)


def validate_marker(store: RunStore, rel: str, data: object) -> Marker:
    """Parsed JSON as a marker, or `BadMarker` naming the file and what is wrong with it."""
    try:
        return Marker.model_validate(data)
    except ValidationError as exc:
        raise BadMarker(f"{store.path(rel)}: not a commit marker ({why_invalid(exc)})") from exc


def read_marker(store: RunStore, table: str, shard_id: int) -> Marker | None:
    return parse_marker(store, marker_file(table, shard_id))


def size_problem(rel: str, info: pafs.FileInfo | Listed | None, entry: FileEntry) -> str | None:
    """Why a file's listing does not match its marker entry (missing, another size); None when it does."""
    if info is None or (isinstance(info, pafs.FileInfo) and info.type != pafs.FileType.File):
        return f"{rel} is missing"
    if info.size != entry.bytes:
        return f"{rel} has {info.size} bytes, its marker says {entry.bytes} (truncated or rewritten)"
    return None


def sha_problem(rel: str) -> str:
    return f"{rel} does not match its sha256 (changed or corrupt on disk)"


def check_files(store: RunStore, marker: Marker, deep: bool = True, listing: Listing | None = None) -> str | None:
    """Why the files a marker lists no longer match it (None when they all do). Content only when `deep`.

    With a `listing`, sizes come from it (no request per file), and on S3 a deep check compares the listed
    ETag with the MD5 the marker recorded, so the bytes need not be downloaded when they agree; otherwise
    (no MD5 recorded, a multipart ETag, an encrypted object whose ETag is not its MD5, or a changed file)
    the file is read and its sha256 decides."""
    for rel, entry in marker.files.items():
        listed = listing.file(rel) if listing is not None else None
        problem = size_problem(rel, listed if listing is not None else store.info(rel), entry)
        if problem:
            return problem
        if not deep:
            continue
        if listed is not None and listed.md5 and listed.md5 == entry.md5:
            continue  # the store's own MD5 of the object is the one the marker recorded
        # No MD5 to compare, or another one: the sha256 decides. An ETag is not always the MD5 (SSE-KMS and
        # SSE-C encrypted objects on AWS), so a differing ETag alone never condemns a file.
        if hashlib.sha256(store.read_bytes(rel)).hexdigest() != entry.sha256:
            return sha_problem(rel)
    return None


def read_committed(store: RunStore, rel: str, marker: Marker, columns: Sequence[str] | None = None) -> pa.Table:
    """Read one file of a committed shard, verifying it against its marker first; with `columns`, only
    those of them the file has (the whole file is still verified)."""
    entry = marker.files.get(rel)
    if entry is None:
        raise ShardCorrupt(f"{store.path(rel)}: not listed in its marker")
    try:
        data = store.read_bytes(rel)
    except FileNotFoundError as exc:
        raise ShardCorrupt(f"{store.path(rel)}: missing, although its marker names it") from exc
    if hashlib.sha256(data).hexdigest() != entry.sha256:
        raise ShardCorrupt(f"{store.path(rel)}: sha256 does not match its marker (file changed or corrupt)")
    source = pq.ParquetFile(pa.BufferReader(data), page_checksum_verification=True)
    if columns is not None:
        names = set(source.schema_arrow.names)
        columns = [c for c in columns if c in names]
    # A shard file is small: decoding its column chunks on threads costs more than it saves (1.7 against
    # 1.35 ms for an annotations shard on 2 cores).
    table = source.read(columns=columns, use_threads=len(data) >= ZSTD_FROM_BYTES)
    if table.num_rows != entry.rows:
        raise ShardCorrupt(f"{store.path(rel)}: {table.num_rows} rows, marker says {entry.rows}")
    return table


def record_failure(
    store: RunStore, table: str, shard_id: int, fingerprint: str, error: str, epoch: int | None = None
) -> None:
    """Note that a whole (stage, shard) failed; it stays uncommitted and the next run tries it again."""
    check_epoch(store, epoch)
    failure = Failure(
        table=table, shard_id=shard_id, fingerprint=fingerprint, error=error, at=time.time(), epoch=epoch
    )
    store.write_bytes_atomic(failure_file(table, shard_id), failure.model_dump_json().encode())


def read_failure(store: RunStore, table: str, shard_id: int) -> Failure | None:
    """The failure record of a (table, shard), None when there is none or it is unreadable (it only informs)."""
    try:
        data = store.read_json(failure_file(table, shard_id))
        return Failure.model_validate(data) if data is not None else None
    except (ValueError, ValidationError):
        return None


def clear_failure(store: RunStore, table: str, shard_id: int) -> None:
    store.remove(failure_file(table, shard_id))


def drop_shard(store: RunStore, table: str, shard_id: int, also: Iterable[str] = ()) -> None:
    """Remove a (table, shard): its marker first (so nothing vouches for what follows), then its files.

    The files are those the marker names, the shard's data file, and `also` (e.g. its errors file), so a
    shard whose marker is unreadable still goes entirely."""
    try:
        marker = read_marker(store, table, shard_id)
    except BadMarker:
        marker = None
    store.remove(marker_file(table, shard_id))
    for rel in {data_file(table, shard_id), *also, *(marker.files if marker else ())}:
        store.remove(rel)
    store.remove(failure_file(table, shard_id))


def marked_shards(store: RunStore, table: str) -> list[int]:
    """Shard ids that have a marker file for `table`, from one listing (the markers are not read)."""
    ids = (marker_shard(name) for name in store.list_dir(f"{COMMITS}/{table}"))
    return sorted(i for i in ids if i is not None)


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


__all__ = [
    "BadMarker",
    "ShardCorrupt",
    "check_files",
    "clear_failure",
    "commit_shard",
    "drop_shard",
    "encode_parquet",
    "marked_shards",
    "marker_bytes",
    "parse_marker",
    "read_committed",
    "read_failure",
    "read_marker",
    "record_failure",
    "remove_temp_files",
    "schema_hash",
    "sha_problem",
    "size_problem",
    "validate_marker",
]
