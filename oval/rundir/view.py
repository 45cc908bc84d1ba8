"""A run directory as its readers see it: run.json, a snapshot of its markers, and which shards are current.

Planning, status, progress, reports and the mixture builder all ask the same questions (is this shard
committed under this fingerprint? are its inputs the ones it was computed from? which of its files may be
read?); they ask them here, through `RunDir` and `Markers`, never by opening marker files themselves.
"""

from __future__ import annotations

import hashlib
import threading
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field

from pydantic import ValidationError

from oval.rundir.commit import (
    BadMarker,
    check_files,
    marked_shards,
    marker_bytes,
    read_failure,
    read_marker,
    validate_marker,
)
from oval.rundir.compact import Compaction, current_compaction, read_compaction, run_state
from oval.rundir.fence import RunConflict
from oval.rundir.index import Entries, read_index, write_index
from oval.rundir.layout import COMMITS, RUN_FILE, failure_file, marker_file, marker_shard, shard_name
from oval.rundir.listing import Listing
from oval.rundir.marker import MARKER_VERSION, Failure, Marker, RunFile, why_invalid
from oval.rundir.store import MAX_JSON_BYTES, RunStore
from oval.rundir.verify import VerifyCache


class Markers:
    """The markers of a run, each read at most once: one consistent snapshot for one decision.

    `Markers(store)` reads a marker when asked: one GET, what a worker deciding its own shard needs.
    `Markers.listed(store)` is the driver's view of every shard (planning, status, progress, summaries,
    reports): each `_commits/<table>/` folder is listed once, a marker the listing does not show is absent
    without a request, failure records and file sizes come from listings too, and on S3 a marker whose ETag
    is the one in the table's index (`index.py`) is taken from there, so a rerun with nothing changed
    reads no marker. `save_index()` writes what this snapshot learnt for the next one. Thread-safe.
    """

    def __init__(self, store: RunStore, listing: Listing | None = None) -> None:
        self.store = store
        self.listing = listing
        self.reads = 0  # markers read from the store (not from the index)
        self._cache: dict[tuple[str, int], Marker | BadMarker | None] = {}
        self._index: dict[str, Entries] = {}  # S3: the index as loaded, per table
        self._known: dict[str, Entries] = {}  # S3: entries whose ETag this snapshot matched to the bytes
        self._lock = threading.Lock()

    @classmethod
    def listed(cls, store: RunStore) -> Markers:
        return cls(store, Listing(store))

    @property
    def _indexed(self) -> bool:
        return self.listing is not None and self.listing.s3

    def get(self, table: str, shard_id: int) -> Marker | None:
        """The marker, None when there is none; raises `BadMarker` when it is unreadable."""
        key = (table, shard_id)
        if key not in self._cache:
            self._cache[key] = self._load(table, shard_id)
        value = self._cache[key]
        if isinstance(value, BadMarker):
            raise value
        return value

    def _load(self, table: str, shard_id: int) -> Marker | BadMarker | None:
        rel = marker_file(table, shard_id)
        if self.listing is None:
            try:
                return read_marker(self.store, table, shard_id)
            except BadMarker as exc:
                return exc
        listed = self.listing.file(rel)
        if listed is None:
            return None
        if self._indexed:
            hit = self._table_index(table).get(shard_id)
            if hit and hit[0] == listed.stamp:
                try:
                    marker = Marker.model_validate_json(hit[1])
                except ValidationError:
                    pass  # an entry of another marker format: read the marker itself
                else:
                    self._remember(table, shard_id, hit)
                    return marker
        if listed.size > MAX_JSON_BYTES:  # refused from the listing, before a download
            return BadMarker(f"{self.store.path(rel)}: {listed.size} bytes, too large for a commit marker")
        try:
            data = self.store.read_bytes(rel)
        except FileNotFoundError:
            return None  # removed since the listing
        self.reads += 1
        try:
            marker = validate_marker(self.store, rel, self.store.decode_json(rel, data))
        except BadMarker as exc:
            return exc
        except ValueError as exc:  # what parse_marker says of a marker that is not JSON
            return BadMarker(str(exc))
        # Indexed only when the bytes read are the listed object's (its ETag is their MD5): never an entry
        # whose content and ETag belong to two different writes.
        if self._indexed and listed.md5 and hashlib.md5(data, usedforsecurity=False).hexdigest() == listed.md5:
            self._remember(table, shard_id, (listed.stamp, marker.model_dump_json()))
        return marker

    def committed(self, marker: Marker) -> None:
        """A marker this process has just written: known without reading it back, and on S3 indexed under the
        ETag its bytes get (a single PutObject's ETag is their MD5)."""
        self._cache[(marker.table, marker.shard_id)] = marker
        if self._indexed:
            etag = hashlib.md5(marker_bytes(marker), usedforsecurity=False).hexdigest()
            self._remember(marker.table, marker.shard_id, (etag, marker.model_dump_json()))

    def _table_index(self, table: str) -> Entries:
        with self._lock:
            if table not in self._index:
                self._index[table] = read_index(self.store, table)
            return self._index[table]

    def _remember(self, table: str, shard_id: int, entry: tuple[str, str]) -> None:
        with self._lock:
            self._known.setdefault(table, {})[shard_id] = entry

    def save_index(self) -> int:
        """Write the index of every table whose markers this snapshot read and whose index is out of date
        (S3 only; elsewhere reading a marker costs no round trip). Returns how many indexes were written."""
        if not self._indexed:
            return 0
        written = 0
        for table, known in sorted(self._known.items()):
            listed = self.listing.folder(f"{COMMITS}/{table}")
            current = {
                s: e for s, e in known.items() if (now := listed.get(f"{shard_name(s)}.json")) and now.stamp == e[0]
            }
            if current != self._index.get(table):
                write_index(self.store, table, current)
                self._index[table] = current
                written += 1
        return written

    def problem(self, table: str, shard_id: int) -> str | None:
        """Why the marker is unreadable, None when it is readable or absent."""
        try:
            self.get(table, shard_id)
        except BadMarker as exc:
            return str(exc)
        return None

    def current(self, table: str, shard_id: int, fingerprint: str) -> Marker | None:
        """The marker if it is readable, of this format version and under `fingerprint`; else None."""
        try:
            marker = self.get(table, shard_id)
        except BadMarker:
            return None
        if marker is None or marker.version != MARKER_VERSION or marker.fingerprint != fingerprint:
            return None
        return marker

    def shards(self, table: str) -> list[int]:
        """Shard ids that have a marker file for `table` (the markers are not read)."""
        if self.listing is None:
            return marked_shards(self.store, table)
        names = self.listing.folder(f"{COMMITS}/{table}")
        return sorted(s for name in names if (s := marker_shard(name)) is not None)

    def readable(self, tables: list[str]) -> list[Marker]:
        """Every readable marker of `tables`, whatever its fingerprint (found by listing `_commits/<table>`)."""
        out = []
        for table in tables:
            for shard_id in self.shards(table):
                try:
                    marker = self.get(table, shard_id)
                except BadMarker:
                    continue
                if marker:
                    out.append(marker)
        return out

    def failure(self, table: str, shard_id: int) -> Failure | None:
        """The failure record of a (table, shard), from the listing when there is one (no request if absent)."""
        if self.listing is not None and self.listing.file(failure_file(table, shard_id)) is None:
            return None
        return read_failure(self.store, table, shard_id)

    def files_problem(self, marker: Marker, deep: bool = False) -> str | None:
        """Why the files `marker` names no longer match it (see `check_files`), from listings when listed."""
        return check_files(self.store, marker, deep, self.listing)

    def forget(self, table: str, shard_id: int) -> None:
        """The marker was removed or replaced: drop it from this snapshot (and from its listing)."""
        self._cache.pop((table, shard_id), None)
        if self.listing is not None:
            self.listing.drop(marker_file(table, shard_id))
            self.listing.drop(failure_file(table, shard_id))
        with self._lock:
            self._known.get(table, {}).pop(shard_id, None)

    def refresh(self, table: str) -> None:
        """List `_commits/<table>/` again and forget every marker whose stamp changed (live progress)."""
        if self.listing is None:
            self._cache = {k: v for k, v in self._cache.items() if k[0] != table}
            return
        folder = f"{COMMITS}/{table}"
        if not self.listing.listed(folder):
            return  # nothing of it is known yet: the first question lists it
        before = dict(self.listing.folder(folder))
        self.listing.forget(folder)
        after = self.listing.folder(folder)
        for name in before.keys() | after.keys():
            shard_id = marker_shard(name)
            if shard_id is not None and after.get(name) != before.get(name):
                self._cache.pop((table, shard_id), None)


@dataclass
class TableCoverage:
    """How much of one table a reader may trust."""

    table: str
    shards: int
    complete: list[int] = field(default_factory=list)  # current, inputs match, files verified
    missing: dict[str, int] = field(default_factory=dict)  # reason -> shards
    corrupt: list[str] = field(default_factory=list)  # 'table/shard-N: why'

    @property
    def incomplete(self) -> int:
        return self.shards - len(self.complete)

    def describe(self) -> str:
        parts = [f"{n} {why}" for why, n in sorted(self.missing.items())]
        if self.corrupt:
            parts.append(f"{len(self.corrupt)} corrupt")
        return f"{self.table} {len(self.complete)}/{self.shards} ({', '.join(parts)})"


class RunDir:
    """An existing run directory, opened for reading; `run_file` is None for a folder another tool wrote."""

    def __init__(self, uri: str, run_file: RunFile | None, store: RunStore) -> None:
        self.uri, self.run_file, self.store = uri, run_file, store
        self.markers = Markers.listed(store)
        self._coverage: dict[tuple[str, bool], TableCoverage] = {}
        self._compaction: list[Compaction | None] = []  # [] until asked; then [the verified record or None]
        # Where `compaction` runs the state check when a report reads beside it (`reports.runs.checks_beside`):
        # the check's future and the state the record was made in, until `compaction_confirmed` asks.
        self.state_checks: Executor | None = None
        self._state_check: tuple[str, Future[str]] | None = None
        self._legacy_check: Future[None] | None = None  # `open` with state_checks: the old-layout check

    @classmethod
    def open(cls, uri: str, state_checks: Executor | None = None) -> RunDir:
        """The run directory at `uri`; `RunConflict` for one of OVAL's old layout. With `state_checks`, that
        check (a listing of every table folder's names) runs there, and `compaction_confirmed` waits for it."""
        from oval.rundir.migrate import refuse_legacy

        store = RunStore.open(uri, create=False)
        if store.info("").type.name != "Directory":
            raise RunConflict(f"{uri}: no such run directory")
        run_file = read_run_file(store)
        rd = cls(uri, run_file, store)
        rd.state_checks = state_checks
        if run_file is not None and state_checks is not None:
            rd._legacy_check = state_checks.submit(refuse_legacy, store)
        elif run_file is not None:
            refuse_legacy(store)
        return rd

    @property
    def shard_ids(self) -> list[int]:
        return list(range(self.run_file.shards if self.run_file else 0))

    @property
    def tables(self) -> list[str]:
        return list(self.run_file.fingerprints) if self.run_file else []

    def fingerprint(self, table: str) -> str:
        if self.run_file is None or table not in self.run_file.fingerprints:
            raise RunConflict(f"{self.store.path(RUN_FILE)}: no fingerprint for table {table!r}")
        return self.run_file.fingerprints[table]

    def current(self, table: str, shard_id: int) -> Marker | None:
        return self.markers.current(table, shard_id, self.fingerprint(table))

    def failure(self, table: str, shard_id: int) -> Failure | None:
        failure = self.markers.failure(table, shard_id)
        return failure if failure and failure.fingerprint == self.fingerprint(table) else None

    def inputs_match(self, marker: Marker) -> bool:
        """Every input shard the marker recorded is still the committed one (same data sha256)."""
        for table, sha in marker.inputs.items():
            upstream = self.current(table, marker.shard_id) if table in self.tables else None
            if upstream is None or upstream.data_sha != sha:
                return False
        return True

    def coverage(self, table: str, cache: VerifyCache | None = None) -> TableCoverage:
        """Which shards of `table` are complete: current, inputs unchanged, and (with `cache`) every file
        verified by size and sha256 (cached by size and mtime, so an unchanged file is hashed once)."""
        key = (table, cache is not None)
        if key in self._coverage:
            return self._coverage[key]
        cov = TableCoverage(table, len(self.shard_ids))
        for s in self.shard_ids:
            problem = self.markers.problem(table, s)
            marker = self.current(table, s)
            if problem:
                cov.corrupt.append(f"{table}/{shard_name(s)}: {problem}")
            elif marker is None:
                cov.missing["not committed"] = cov.missing.get("not committed", 0) + 1
            elif not self.inputs_match(marker):
                cov.missing["stale (inputs changed)"] = cov.missing.get("stale (inputs changed)", 0) + 1
            elif why := (cache.check(marker, self.markers.listing) if cache else self.markers.files_problem(marker)):
                cov.corrupt.append(f"{table}/{shard_name(s)}: {why}")
            else:
                cov.complete.append(s)
        self._coverage[key] = cov
        return cov

    def compaction(self, cache: VerifyCache) -> Compaction | None:
        """The run's compacted report tables (`compact.py`) when the run is still in the state they were made
        from and every compacted file verifies; None when the shards must be read.

        With `state_checks`, whether the run is still in that state is checked on it while the caller goes
        on with the record, and `compaction_confirmed` says (at paper scale the check is a stat of each of
        ~365k marker and shard files, seconds that a report's query can run beside)."""
        if not self._compaction:
            record = None
            if self.run_file is not None and self.markers.listing is not None:
                if self.state_checks is None:
                    record = current_compaction(self.store, self.tables, self.markers.listing)
                elif (record := read_compaction(self.store)) is not None:
                    check = self.state_checks.submit(run_state, self.store, self.tables, self.markers.listing)
                    self._state_check = (record.state, check)
                if record is not None and cache.check_files(record.files, self.markers.listing):
                    record = None  # a corrupt compacted file: the shards still hold the verified rows
                    self._state_check = None  # and the state no longer matters
            self._compaction.append(record)
        return self._compaction[0]

    def compaction_confirmed(self) -> bool:
        """False when the state check `compaction` left running found the run changed since its compaction (what
        was read from the record must then be read again), or the old-layout check `open` left running found
        old markers; True when there was nothing to wait for."""
        if self._legacy_check is not None and self._legacy_check.exception() is not None:
            return False  # made again without the checks beside, the old layout is refused as it should be
        if self._state_check is None:
            return True
        recorded, check = self._state_check
        if check.exception() is not None:
            return False  # made again with the check in line, whatever failed says so where it always has
        return check.result() == recorded

    def files(
        self, table: str, cache: VerifyCache, folder: str | None = None, with_table: str | None = None
    ) -> list[str]:
        """Local paths of the verified files under `folder` (default: the table's own) of `table`'s complete
        shards; `with_table` keeps only the shards where that table is complete too. Where the run is
        complete and compacted, the compacted files of `table` hold exactly those rows, and are returned.

        A remote run's objects come as verified, content-addressed local copies (`VerifyCache.local_copy`):
        the readers are DuckDB queries, and DuckDB's own object-storage support is an extension."""
        folder = folder or table
        compacted = self.compaction(cache)
        if compacted is not None and folder == table and table in compacted.tables:
            return [
                self.store.path(rel) if self.store.is_local else cache.local_copy(rel, compacted.files[rel].sha256)
                for rel in compacted.tables[table]
            ]
        keep = set(self.coverage(with_table, cache).complete) if with_table else None
        out = []
        for s in self.coverage(table, cache).complete:
            if keep is not None and s not in keep:
                continue
            for rel, entry in self.current(table, s).files.items():
                if rel.startswith(folder + "/"):
                    out.append(self.store.path(rel) if self.store.is_local else cache.local_copy(rel, entry.sha256))
        return out


def read_run_file(store: RunStore) -> RunFile | None:
    """run.json, None when there is none; `RunConflict` naming the file when it is unreadable."""
    try:
        data = store.read_json(RUN_FILE)
        return RunFile.model_validate(data) if data is not None else None
    except ValueError as exc:
        why = why_invalid(exc) if isinstance(exc, ValidationError) else str(exc)
        raise RunConflict(f"{store.path(RUN_FILE)}: unreadable ({why}); is this an OVAL run directory?") from exc


__all__ = ["Markers", "RunDir", "TableCoverage", "read_run_file"]
