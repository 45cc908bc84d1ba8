"""Compacted report tables: a complete run's `frames` and `annotations` as a few large Parquet files.

At the paper's scale a run has 40,625 shards. A report over the shards opens 81,250 files (4.5-6 s per DuckDB
pass on 2 cores, however few rows it needs) and first decides that every shard of every table is complete,
which reads 284k markers (7.7 s). So once a run is complete, the driver writes each table's shards,
concatenated in shard order, to `R/_compacted/<table>/part-NNNNN.parquet`, then `R/_commits/compacted.json`,
last, naming those files (rows, bytes, sha256) and the run *state* they were made from: the sha256 of
run.json and of the listing (names, sizes, stamps) of every table's marker folder and of the `frames/` and
`annotations/` folders themselves.

A reader lists those folders (one listing each: no marker is read), and where the state is the recorded
one, the run is still exactly as complete as it was and the compacted files hold exactly its shards' rows.
Any commit, failure record or config change since, or a shard file rewritten or deleted behind its
marker's back, changes the state, and the reader goes back to verifying the shards (and so names what is
wrong); a stale or corrupt compaction is a cost, never a wrong answer.
"""

from __future__ import annotations

import hashlib
import io
import time
from collections.abc import Iterable, Iterator

import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from oval.rundir.commit import ShardCorrupt, read_committed, sha_problem
from oval.rundir.layout import COMMITS, COMPACTED, COMPACTED_FILE, RUN_FILE, compacted_file, data_file
from oval.rundir.listing import Listing
from oval.rundir.marker import FileEntry, Marker
from oval.rundir.store import RunStore

COMPACTION_VERSION = 1
REPORT_TABLES = ("frames", "annotations")  # what the reports read; the other tables stay per shard
ROWS_PER_FILE = 2_000_000  # ~100 MB of annotations: a handful of files at paper scale, each one PUT on S3
ROW_GROUP = 122_880  # DuckDB's own row-group size: its unit of parallel work


class Compaction(BaseModel):
    """`R/_commits/compacted.json`: what `R/_compacted/` holds, and the run state it was made from."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    version: int = Field(description="Record format version; another version is not read.")
    state: str = Field(
        description="sha256 of run.json and of the listings of every table's marker folder and of the compacted "
        "tables' own folders."
    )
    shards: int = Field(ge=0, description="Shards of the run, each one in every compacted table.")
    tables: dict[str, list[str]] = Field(description="Compacted files of each table, in shard order.")
    files: dict[str, FileEntry] = Field(description="Every compacted file, by relative path.")
    shard_rows: dict[str, list[int]] = Field(
        default_factory=dict,
        description="Rows of each shard of each compacted table, in shard order (where shard k's rows start in "
        "the concatenation of the table's files); empty in records written before it was kept.",
    )
    error_rows: dict[str, int] | None = Field(
        default=None,
        description="Rows of each table's error files (the records that failed in the stage writing it), summed "
        "over the shards, for the tables whose markers the compaction was given; None in records written before "
        "it was kept.",
    )
    made_at: float = Field(description="Unix time of the compaction.")

    def keeps_shard_rows(self) -> bool:
        """Whether `shard_rows` has every shard of every compacted table (not a record from before it)."""
        return all(len(self.shard_rows.get(t, [])) == self.shards for t in self.tables)


def run_state(store: RunStore, tables: Iterable[str], listing: Listing) -> str:
    """sha256 of run.json, the listing of each table's `_commits/<table>/` folder (markers and failure records)
    and the listing of the compacted tables' own folders, each file by name, size and stamp (the mtime in
    ns, or on S3 the ETag). The shard files of `REPORT_TABLES` count too: one rewritten or deleted behind its
    marker's back makes the reports verify the shards again, and so name it, as they did before compaction."""
    tables = sorted(tables)
    digest = hashlib.sha256(store.read_bytes(RUN_FILE))
    folders = [f"{COMMITS}/{t}" for t in tables] + [t for t in REPORT_TABLES if t in tables]
    for folder in folders:
        digest.update(listing.lines(folder).encode())
    return digest.hexdigest()


def read_compaction(store: RunStore) -> Compaction | None:
    """The compaction record; None when there is none or it is unreadable (the shards are read instead)."""
    try:
        data = store.read_bytes(COMPACTED_FILE)
        record = Compaction.model_validate_json(data)
    except (FileNotFoundError, ValidationError, ValueError):
        return None
    return record if record.version == COMPACTION_VERSION else None


def current_compaction(store: RunStore, tables: Iterable[str], listing: Listing) -> Compaction | None:
    """The compaction record when the run's state is still the one it was made from, else None."""
    record = read_compaction(store)
    if record is None or record.state != run_state(store, tables, listing):
        return None
    return record


def _parts(tables: Iterator[pa.Table], rows_per_file: int) -> Iterator[pa.Table]:
    """The shard tables regrouped into files of at least `rows_per_file` rows (the last one smaller); one
    file, empty but with the schema, when every shard is empty."""
    held: list[pa.Table] = []
    count, written = 0, False
    for table in tables:
        held.append(table)
        count += table.num_rows
        if count >= rows_per_file:
            yield pa.concat_tables(held)
            held, count, written = [], 0, True
    if held and (count or not written):
        yield pa.concat_tables(held)


def _encode(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", write_page_checksum=True, row_group_size=ROW_GROUP)
    return sink.getvalue()


def compact(
    store: RunStore,
    tables: Iterable[str],
    markers: dict[str, list[Marker]],
    rows_per_file: int = ROWS_PER_FILE,
) -> Compaction:
    """Write the compacted copy of `REPORT_TABLES` from `markers` (each table's current marker of every shard,
    in shard order, taken from a complete run) and its record, last. Every shard file is verified by sha256
    as it is read. The caller holds the run's lock and has checked that the run is complete; `tables` are
    all of the run's tables (their marker folders make the state). The record counts the error rows of every
    table in `markers` from the markers' file entries: a report learns how many images failed without
    opening an error file."""
    tables = list(tables)
    state = run_state(store, tables, Listing(store))  # before reading: a change meanwhile makes it stale
    store.remove(COMPACTED_FILE)  # an old record must never vouch for new bytes
    shards = {len(ms) for ms in markers.values()}
    if len(shards) != 1:
        raise ValueError(f"compact: tables have different shard counts {sorted(shards)}")
    files: dict[str, FileEntry] = {}
    by_table: dict[str, list[str]] = {}
    shard_rows: dict[str, list[int]] = {}
    for table in REPORT_TABLES:
        if table not in markers:
            continue
        shard_rows[table] = [m.files[data_file(table, m.shard_id)].rows for m in markers[table]]
        shard_tables = (read_committed(store, data_file(table, m.shard_id), m) for m in markers[table])
        by_table[table] = []
        for part, rows in enumerate(_parts(shard_tables, rows_per_file)):
            rel = compacted_file(table, part)
            data = _encode(rows)
            store.write_bytes_atomic(rel, data)
            files[rel] = FileEntry(
                path=rel, rows=rows.num_rows, bytes=len(data), sha256=hashlib.sha256(data).hexdigest()
            )
            by_table[table].append(rel)
        # Parts past the new end (the run shrank) would otherwise sit beside the new ones.
        for info in store.list_files(f"{COMPACTED}/{table}"):
            rel = store.rel(info.path)
            if rel not in files:
                store.remove(rel)
    record = Compaction(
        version=COMPACTION_VERSION,
        state=state,
        shards=shards.pop(),
        tables=by_table,
        files=files,
        shard_rows=shard_rows,
        error_rows={t: sum(m.error_rows for m in ms) for t, ms in markers.items()},
        made_at=time.time(),
    )
    store.write_bytes_atomic(COMPACTED_FILE, record.model_dump_json(indent=1).encode())
    return record


def read_compacted_rows(
    store: RunStore, record: Compaction, table: str, start: int, stop: int, columns: list[str] | None = None
) -> pa.Table:
    """Rows [start, stop) of `table`'s compacted files, taken as one sequence in shard order.

    Only the row groups that hold those rows are read, in batches, stopping at `stop`, so a reader that takes
    a few thousand rows does not decode a whole row group of 122,880. The whole files' sha256 is the caller's
    to check (once, e.g. by `RunView.compaction`); here every page read is checked against its CRC, and a file
    whose rows differ from the record's is `ShardCorrupt`. With `columns`, only those of them the files have."""
    rels = record.tables.get(table, [])
    total = sum(record.files[rel].rows for rel in rels)
    if not rels or not 0 <= start <= stop <= total:
        raise ShardCorrupt(f"{store.path(COMPACTED_FILE)}: {table} has {total} rows, not rows {start}-{stop}")
    parts: list[pa.Table] = []
    offset = 0
    for rel in rels:
        rows = record.files[rel].rows
        lo, hi = max(start, offset), min(stop, offset + rows)
        if lo < hi or (start == stop and not parts):  # an empty range still gives the columns
            parts.append(_file_rows(store, rel, record.files[rel], lo - offset, max(lo, hi) - offset, columns))
        offset += rows
        if offset >= stop and parts:
            break
    return pa.concat_tables(parts)


def row_group_starts(store: RunStore, record: Compaction, table: str) -> list[int]:
    """Where each row group of `table`'s compacted files starts, in rows of the whole sequence (from the
    files' footers): a reader that starts at one decodes nothing before its rows."""
    starts, offset = [], 0
    for rel in record.tables.get(table, []):
        with store.fs.open_input_file(store.path(rel)) as handle:
            meta = pq.ParquetFile(handle).metadata
        at = offset
        for g in range(meta.num_row_groups):
            starts.append(at)
            at += meta.row_group(g).num_rows
        offset += record.files[rel].rows
    return starts


def _file_rows(store: RunStore, rel: str, entry: FileEntry, lo: int, hi: int, columns: list[str] | None) -> pa.Table:
    """Rows [lo, hi) of one compacted file."""
    rows = entry.rows
    with store.fs.open_input_file(store.path(rel)) as handle:
        # On object storage each column chunk's bytes come in one coalesced range read, not one per page.
        source = pq.ParquetFile(handle, page_checksum_verification=True, pre_buffer=not store.is_local)
        if source.metadata.num_rows != rows:
            raise ShardCorrupt(f"{store.path(rel)}: {source.metadata.num_rows} rows, the compaction says {rows}")
        schema = source.schema_arrow
        if columns is not None:  # as `read_committed`: the columns asked for that the file has
            columns = [c for c in columns if c in schema.names]
            schema = pa.schema([schema.field(c) for c in columns])
        groups, first, at = [], 0, 0
        for g in range(source.num_row_groups):
            size = source.metadata.row_group(g).num_rows
            if at + size > lo and at < hi:
                if not groups:
                    first = at  # batches come from this row group's start on
                groups.append(g)
            at += size
        batches = []
        if hi > lo:
            seen = first
            try:
                for batch in source.iter_batches(
                    batch_size=8192, row_groups=groups, columns=columns, use_threads=False
                ):
                    end = seen + batch.num_rows
                    if end > lo:
                        batches.append(batch.slice(max(lo - seen, 0), min(hi, end) - max(lo, seen)))
                    seen = end
                    if seen >= hi:
                        break
            except (OSError, pa.ArrowInvalid) as exc:
                # A page that fails its CRC, or whose header no longer decodes (ArrowInvalid or OSError, by
                # where the bytes flipped): corrupt if the file no longer has the bytes the record vouches for;
                # otherwise a fault of the storage (a dropped connection), raised as it is.
                if hashlib.sha256(store.read_bytes(rel)).hexdigest() != entry.sha256:
                    raise ShardCorrupt(f"{store.path(rel)}: {sha_problem(rel)}: {exc}") from exc
                raise
        return pa.Table.from_batches(batches, schema=schema)


__all__ = [
    "COMPACTION_VERSION",
    "REPORT_TABLES",
    "Compaction",
    "compact",
    "current_compaction",
    "read_compacted_rows",
    "read_compaction",
    "row_group_starts",
    "run_state",
]
