"""The marker index of a table on S3: every marker's JSON keyed by the ETag of the object it was read from.

A rerun of a finished 40k-shard run would otherwise GET 280k markers only to learn that nothing changed.
The driver writes `R/_commits/_index/<table>.parquet` after a run; the next driver lists `_commits/<table>/`
(one paginated LIST) and takes a marker from the index only where the listed ETag is the one indexed. The
ETag of a single-part object is the MD5 of its bytes, and an entry is indexed only when the bytes read
had that MD5, so an index entry is exactly the marker object it names: a rewritten marker has another
ETag and is read again. An index that is missing, torn or of another format only costs those reads.
"""

from __future__ import annotations

import io

import pyarrow as pa
import pyarrow.parquet as pq

from oval.rundir.layout import index_file
from oval.rundir.store import RunStore

INDEX_VERSION = "1"
_SCHEMA = pa.schema([("shard_id", pa.int64()), ("etag", pa.string()), ("marker", pa.large_string())])

Entries = dict[int, tuple[str, str]]  # shard id -> (ETag, marker JSON)


def read_index(store: RunStore, table: str) -> Entries:
    """The indexed markers of `table`; {} when there is no usable index."""
    try:
        data = store.read_bytes(index_file(table))
        indexed = pq.read_table(pa.BufferReader(data))
    except (OSError, pa.ArrowException):
        return {}
    meta = indexed.schema.metadata or {}
    if meta.get(b"oval_index") != INDEX_VERSION.encode() or meta.get(b"table") != table.encode():
        return {}
    columns = indexed.to_pydict()
    return dict(zip(columns["shard_id"], zip(columns["etag"], columns["marker"], strict=True), strict=True))


def write_index(store: RunStore, table: str, entries: Entries) -> None:
    shards = sorted(entries)
    indexed = pa.table(
        {
            "shard_id": shards,
            "etag": [entries[s][0] for s in shards],
            "marker": [entries[s][1] for s in shards],
        },
        schema=_SCHEMA.with_metadata({"oval_index": INDEX_VERSION, "table": table}),
    )
    sink = io.BytesIO()
    pq.write_table(indexed, sink, compression="zstd")
    store.write_bytes_atomic(index_file(table), sink.getvalue())


__all__ = ["INDEX_VERSION", "read_index", "write_index"]
