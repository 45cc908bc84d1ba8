"""A run directory as its readers see it: run.json, a snapshot of its markers, and which shards are current.

Planning, status, progress, reports and the mixture builder all ask the same questions (is this shard
committed under this fingerprint? are its inputs the ones it was computed from? which of its files may be
read?); they ask them here, through `RunDir` and `Markers`, never by opening marker files themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pydantic import ValidationError

from oval.rundir.commit import BadMarker, check_files, marked_shards, read_failure, read_marker
from oval.rundir.fence import RunConflict
from oval.rundir.layout import RUN_FILE, shard_name
from oval.rundir.marker import MARKER_VERSION, Failure, Marker, RunFile, why_invalid
from oval.rundir.store import RunStore
from oval.rundir.verify import VerifyCache


class Markers:
    """The markers of a run, each read at most once: one consistent snapshot for one decision."""

    def __init__(self, store: RunStore) -> None:
        self.store = store
        self._cache: dict[tuple[str, int], Marker | BadMarker | None] = {}

    def get(self, table: str, shard_id: int) -> Marker | None:
        """The marker, None when there is none; raises `BadMarker` when it is unreadable."""
        key = (table, shard_id)
        if key not in self._cache:
            try:
                self._cache[key] = read_marker(self.store, table, shard_id)
            except BadMarker as exc:
                self._cache[key] = exc
        value = self._cache[key]
        if isinstance(value, BadMarker):
            raise value
        return value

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

    def readable(self, tables: list[str]) -> list[Marker]:
        """Every readable marker of `tables`, whatever its fingerprint (found by listing `_commits/<table>`)."""
        out = []
        for table in tables:
            for shard_id in marked_shards(self.store, table):
                try:
                    marker = self.get(table, shard_id)
                except BadMarker:
                    continue
                if marker:
                    out.append(marker)
        return out

    def forget(self, table: str, shard_id: int) -> None:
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
        self.markers = Markers(store)
        self._coverage: dict[tuple[str, bool], TableCoverage] = {}

    @classmethod
    def open(cls, uri: str) -> RunDir:
        from oval.rundir.migrate import refuse_legacy

        store = RunStore.open(uri, create=False)
        if store.info("").type.name != "Directory":
            raise RunConflict(f"{uri}: no such run directory")
        run_file = read_run_file(store)
        if run_file is not None:
            refuse_legacy(store)
        return cls(uri, run_file, store)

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
        failure = read_failure(self.store, table, shard_id)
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
            elif why := (cache.check(marker) if cache else check_files(self.store, marker, deep=False)):
                cov.corrupt.append(f"{table}/{shard_name(s)}: {why}")
            else:
                cov.complete.append(s)
        self._coverage[key] = cov
        return cov

    def files(
        self, table: str, cache: VerifyCache, folder: str | None = None, with_table: str | None = None
    ) -> list[str]:
        """Local paths of the verified files under `folder` (default: the table's own) of `table`'s complete
        shards; `with_table` keeps only the shards where that table is complete too.

        A remote run's objects come as verified, content-addressed local copies (`VerifyCache.local_copy`):
        the readers are DuckDB queries, and DuckDB's own object-storage support is an extension."""
        folder = folder or table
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
