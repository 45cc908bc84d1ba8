"""Live progress drawn from the commit markers: per stage, shards committed, rows out, records failed, ETA.

The markers are listed once when the run starts and once when it ends. In between, while the workers post
each commit's stats to the progress board (`board.py`), a poll reads only the events since the last one:
O(new events), not O(shards). Without a board (`attach` never called) every poll re-lists the markers.
Markers, not Ray internals, are the truth, so progress works the same on a cluster and survives restarts. On a
terminal it is a live table of bars; anywhere else (a log file, CI, a pipe) it is one plain line per
stage every `plain_every` seconds and at the end, so a log shows how far a run got.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from oval.rundir import Markers, RunStore

COUNTED = ("rows", "errors", "accept", "reject")


class MarkerProgress:
    def __init__(
        self,
        store: RunStore,
        tables: dict[str, str],
        fingerprints: dict[str, str],
        shard_ids: list[int],
        console: Console,
        to_run: list[int] | None = None,
        interval: float = 2.0,
        plain_every: float = 10.0,
        events: bool = False,
    ) -> None:
        self.store, self.tables, self.fingerprints, self.shard_ids = store, tables, fingerprints, shard_ids
        self.console = console
        self.interval, self.plain_every = interval, plain_every
        self.live = console.is_terminal
        # A shard being recomputed still has its old marker until its new one lands: count it only once the
        # marker is newer than this run, so the bars show this run's work rather than the previous one's.
        self.to_run = set(shard_ids if to_run is None else to_run)
        self.since = time.time()
        self.done: dict[str, dict[int, dict[str, Any]]] = {t: {} for t in tables}
        self.totals: dict[str, dict[str, int]] = {t: dict.fromkeys(COUNTED, 0) for t in tables}
        # One listed snapshot for the whole run, listed at its start and its end (and at every poll when no
        # board is attached): a listing reads only the markers that appeared or changed since the last one
        # (on S3, unchanged ones come from the index).
        self.markers = Markers.listed(store)
        self._wanted = set(shard_ids)
        self._stop = threading.Event()
        self._last_plain = 0.0
        self._fetch: Callable[[int], tuple[list[tuple[str, int, dict[str, Any]]], int]] | None = None
        # `events`: a board will be attached (run_stages makes it once Ray is up); until then nothing can
        # have changed since the first listing, so the loop only redraws instead of listing again.
        self._await_board = events
        self._cursor = 0
        self._lock = threading.Lock()
        # Narrow terminals drop the bar first, so the counts and the times always fit.
        bar = [BarColumn(bar_width=None if console.width >= 120 else 12)] if console.width >= 90 else []
        self.progress = Progress(
            TextColumn("{task.description:<9}"),
            *bar,
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            console=console,
            transient=False,
            disable=not self.live,
            auto_refresh=False,  # redrawn once per poll (`_draw`), not 10 times a second by rich's own thread
        )
        self.task_ids = {
            t: self.progress.add_task(stage, total=len(shard_ids), info="") for t, stage in tables.items()
        }

    def _count(self, table: str, shard_id: int, stats: dict[str, Any]) -> None:
        """Record a shard's stats, keeping each table's totals up to date: a poll costs O(new events)."""
        old = self.done[table].get(shard_id)
        for key in COUNTED:
            self.totals[table][key] += int(stats.get(key, 0)) - (int(old.get(key, 0)) if old else 0)
        self.done[table][shard_id] = stats

    def _info(self, table: str) -> str:
        totals = self.totals[table]
        rows, errors, accepted, rejected = (totals[k] for k in COUNTED)
        verdicts = table in ("judgments", "annotations")
        if self.console.width < 100:  # 80 columns: counts, elapsed and ETA must all fit on one line
            info = f"{rows:>7} rows {errors:>4} fail"
            return info + (f" {accepted:>6} acc {rejected:>6} rej" if verdicts else " " * 22)
        info = f"rows {rows:>7}  failed {errors:>5}"
        return info + (f"  accept {accepted:>6}  reject {rejected:>6}" if verdicts else " " * 30)

    def attach(self, fetch: Callable[[int], tuple[list[tuple[str, int, dict[str, Any]]], int]]) -> None:
        """Read the workers' commit events from now on (`fetch(cursor)` -> events after it, next cursor)."""
        with self._lock:
            self._fetch, self._cursor, self._await_board = fetch, 0, False

    def detach(self) -> None:
        """The workers are done: read the last events, then only the final listing is left (`__exit__`)."""
        self.poll()
        with self._lock:
            self._fetch, self._await_board = None, True

    def poll(self, final: bool = False) -> None:
        with self._lock:
            if self._await_board and not final:
                self._draw(final)
                return
            fetch = None if final else self._fetch
            if fetch is not None:
                try:
                    events, self._cursor = fetch(self._cursor)
                except Exception:  # the board is gone (Ray shutting down): back to listing the markers
                    self._fetch = None
                    events = None
            if fetch is not None and events is not None:
                for table, shard_id, stats in events:
                    if table in self.done and shard_id in self._wanted:
                        self._count(table, shard_id, stats)
                self._draw(final)
                return
        self._list(final)

    def _list(self, final: bool) -> None:
        """One listing of `_commits/<table>/` per table; a marker is read only when it is new or changed since
        the last poll, so an idle poll of a 40k-shard run on S3 costs one paginated LIST per table and no GET."""
        for table, seen in self.done.items():
            self.markers.refresh(table)
            for shard_id in self.markers.shards(table):
                if shard_id in seen or shard_id not in self._wanted:
                    continue
                marker = self.markers.current(table, shard_id, self.fingerprints[table])
                if marker is None:
                    continue
                if final or shard_id not in self.to_run or marker.committed_at >= self.since:
                    self._count(table, shard_id, marker.stats)
        self._draw(final)

    def _draw(self, final: bool) -> None:
        for table, seen in self.done.items():
            self.progress.update(self.task_ids[table], completed=len(seen), info=self._info(table))
        if self.live:
            self.progress.refresh()
        if not self.live and (final or time.monotonic() - self._last_plain >= self.plain_every):
            self._last_plain = time.monotonic()
            elapsed = time.time() - self.since
            for table, stage in self.tables.items():
                line = f"{stage:<9} {len(self.done[table]):>6}/{len(self.shard_ids)} shards  {self._info(table)}"
                self.console.print(f"{line}  {elapsed:6.0f} s", highlight=False, soft_wrap=True)

    def _loop(self) -> None:
        wait = self.interval
        while not self._stop.wait(wait):
            listing = self._fetch is None and not self._await_board
            started = time.perf_counter()
            self.poll()
            # Listing a large run takes a while (40 LIST pages per table at 40k shards): keep listing to at
            # most a twentieth of the driver's time, whatever the run's size. Reading the board is one small
            # call (the first one waits for its actor to start), so it keeps the interval.
            wait = max(self.interval, 20 * (time.perf_counter() - started)) if listing else self.interval

    def __enter__(self) -> MarkerProgress:
        self.progress.start()
        self._last_plain = time.monotonic()  # the first plain lines after `plain_every`, not at 0/N
        self._list(final=False)  # what earlier runs committed, counted from the start
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.poll(final=True)  # shards a worker found already done keep their earlier marker
        self.progress.stop()
