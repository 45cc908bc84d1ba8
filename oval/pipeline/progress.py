"""Live progress drawn from the commit markers: per stage, records done (images for propose, objects after
it), their rate, records failed and an ETA, with the run's funnel under the bars.

The markers are listed once when the run starts and once when it ends. In between, while the workers post
each commit's stats to the progress board (`board.py`), a poll reads only the events since the last one:
O(new events), not O(shards). Workers also post, at most once a second, how many records of the shard in
hand are done, so a bar moves within a shard instead of once per shard. Without a board (`attach` never
called) every poll re-lists the markers. Markers, not Ray internals, are the truth, so progress works the
same on a cluster and survives restarts. On a terminal it is a live table of bars; anywhere else (a log
file, CI, a pipe) it is one plain line per stage every `plain_every` seconds, less often as the run goes on
(every tenth of its time so far, at most every 5 minutes), and at the end, so a log shows how far a run got.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rich.console import Console, RenderableType
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from oval.rundir import Markers, RunStore

COUNTED = ("records", "rows", "errors", "accept", "reject")
PLAIN_MOST_S = 300.0  # the longest wait between two plain snapshots (see `_plain_interval`)
Fetch = Callable[[int], tuple[list[tuple[str, int, dict[str, Any]]], int, list[tuple[str, int, int, int]]]]


def compact(n: float) -> str:
    """A count in at most 6 characters: 99,999, then 123k, 10.5M, 1.3G."""
    if abs(n) < 1e5:
        return f"{n:,.0f}"
    # The unit a count still shows under after rounding (999,999 is 1.0M, not 1000k).
    div, suffix = next((d, u) for d, u in ((1e9, "G"), (1e6, "M"), (1e3, "k")) if abs(n) >= d * 0.9995 or u == "k")
    value = n / div
    return f"{value:.1f}{suffix}" if abs(value) < 99.95 else f"{value:.0f}{suffix}"


def stats_records(table: str, stats: dict[str, Any]) -> int:
    """The records a committed shard owed: recorded since the live bars count records, else worked out from
    an older marker's counters (an image that failed propose is one error, like an object later on)."""
    if "records" in stats:
        return int(stats["records"])
    done = int(stats.get("images", 0)) if table == "proposals" else int(stats.get("rows", 0))
    return done + int(stats.get("errors", 0))


class _Rate:
    """Records per second while a stage worked: from the poll before its first new record to its latest one."""

    def __init__(self) -> None:
        self.start: tuple[float, int] | None = None
        self.last: tuple[float, int] | None = None
        self.previous: tuple[float, int] | None = None

    def see(self, now: float, records: int) -> None:
        if self.previous is not None and records > self.previous[1]:
            if self.start is None:
                self.start = self.previous
            self.last = (now, records)
        self.previous = (now, records)

    def per_second(self) -> float | None:
        if self.start is None or self.last is None or self.last[0] <= self.start[0]:
            return None
        return (self.last[1] - self.start[1]) / (self.last[0] - self.start[0])


class _Bars(Progress):
    """rich's Progress with one more line under the bars: the run's funnel (none for a mixture)."""

    def __init__(self, *columns: Any, funnel: Callable[[], str] | None, **kwargs: Any) -> None:
        self.funnel = funnel  # before rich's __init__, which renders once
        super().__init__(*columns, **kwargs)

    def get_renderables(self) -> Any:
        yield self.make_tasks_table(self.tasks)
        if self.funnel is not None:
            # Wrapped where it does not fit (a terminal under 70 columns): every count of it stays whole.
            line: RenderableType = Text(self.funnel(), overflow="fold")
            yield line


# The narrowest terminals (columns) where a stage's line still shows its elapsed time, its ETA, its rate.
NARROWEST_WITH_ELAPSED, NARROWEST_WITH_ETA, NARROWEST_WITH_RATE = 66, 58, 48
# What a table's records are, (narrow, wide): a labeling run's stages count images, then objects; a
# mixture counts examples.
_UNITS = {"proposals": ("img", "images"), "examples": ("ex", "examples")}
# Tables whose progress the funnel (images in, objects proposed, verdicts) describes.
_LABEL_TABLES = {"frames", "proposals", "objects", "descriptions", "judgments", "pools", "annotations"}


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
        # Shards in flight: records done and records owed, as their workers last posted them.
        self.working: dict[str, dict[int, tuple[int, int]]] = {t: {} for t in tables}
        self.rates = {t: _Rate() for t in tables}
        # One listed snapshot for the whole run, listed at its start and its end (and at every poll when no
        # board is attached): a listing reads only the markers that appeared or changed since the last one
        # (on S3, unchanged ones come from the index).
        self.markers = Markers.listed(store)
        self._wanted = set(shard_ids)
        self._stop = threading.Event()
        self._last_plain = 0.0
        self._fetch: Fetch | None = None
        # `events`: a board will be attached (run_stages makes it once Ray is up); until then nothing can
        # have changed since the first listing, so the loop only redraws instead of listing again.
        self._await_board = events
        self._cursor = 0
        self._lock = threading.Lock()
        # Width-aware: under 100 columns the shard count becomes a percentage and counts are compact (12.3k),
        # and the bar shows only from 110 columns, so counts, rate and times always fit on one line.
        self.narrow = console.width < 100
        # Narrower than 80 (a split pane), the columns go in this order, the times cut short first: the elapsed
        # time (the same on every line; the summary gives the run's), then the ETA, then the rate.
        width = console.width
        self.with_rate = width >= NARROWEST_WITH_RATE
        self.labeling = bool(_LABEL_TABLES & set(tables))
        bar = [BarColumn(bar_width=None if width >= 130 else 12)] if width >= 110 else []
        done = TextColumn("{task.percentage:>3.0f}%") if self.narrow else MofNCompleteColumn()
        elapsed = [TimeElapsedColumn()] if width >= NARROWEST_WITH_ELAPSED else []
        eta = [TextColumn("eta"), TimeRemainingColumn()] if width >= NARROWEST_WITH_ETA else []
        self.progress = _Bars(
            TextColumn("{task.description:<9}"),
            *bar,
            done,
            TextColumn("{task.fields[info]}"),
            *elapsed,
            *eta,
            console=console,
            transient=False,
            disable=not self.live,
            auto_refresh=False,  # redrawn once per poll (`_draw`), not 10 times a second by rich's own thread
            funnel=self.funnel if self.labeling else None,
        )
        self.task_ids = {
            t: self.progress.add_task(stage, total=len(shard_ids), info=self._info(t)) for t, stage in tables.items()
        }

    def _count(self, table: str, shard_id: int, stats: dict[str, Any]) -> None:
        """Record a shard's stats, keeping each table's totals up to date: a poll costs O(new events)."""
        old = self.done[table].get(shard_id)
        for key in COUNTED:
            new_n = stats_records(table, stats) if key == "records" else int(stats.get(key, 0))
            old_n = 0 if old is None else stats_records(table, old) if key == "records" else int(old.get(key, 0))
            self.totals[table][key] += new_n - old_n
        self.done[table][shard_id] = stats
        self.working[table].pop(shard_id, None)

    def records(self, table: str) -> int:
        """Records done: those of committed shards and those finished so far in shards in flight."""
        return self.totals[table]["records"] + sum(d for d, _ in self.working[table].values())

    def _info(self, table: str) -> str:
        records, errors = self.records(table), self.totals[table]["errors"]
        per_second = self.rates[table].per_second()
        rate = (
            "-/s" if per_second is None else f"{per_second:.1f}/s" if per_second < 100 else f"{compact(per_second)}/s"
        )
        narrow, wide = _UNITS.get(table, ("obj", "objects"))
        if self.narrow:  # 80 columns: percentage, counts, rate, elapsed and ETA all fit on one line
            rate = f" {rate:>8}" if self.with_rate else ""
            return f"{compact(records):>6} {narrow}{rate} {compact(errors):>5} fail"
        return f"{wide:<7} {records:>11,}  {rate:>8}  failed {errors:>7,}"

    def funnel(self) -> str:
        """The run's funnel so far: images in, objects proposed, judged (accepted, rejected), records failed."""
        short = self.console.width < 120
        number = compact if short else (lambda n: f"{n:,}")
        images = self.records("proposals") if "proposals" in self.totals else 0
        proposed = self.totals["proposals"]["rows"] if "proposals" in self.totals else 0
        verdicts = next((self.totals[t] for t in ("annotations", "judgments") if t in self.totals), None)
        failed = sum(t["errors"] for t in self.totals.values())
        img, obj = ("img", "obj") if self.narrow else ("images", "objects")
        if "proposals" in self.totals:
            line = f"{'funnel':<10}{number(images)} {img} → {number(proposed)} {obj}"
        else:  # computing again from a later stage (a new judge config): this run proposes nothing, so its
            # funnel starts at the objects its first stage takes up, not at "0 images → 0 objects"
            first = next(t for t in self.tables if t in _LABEL_TABLES)
            line = f"{'funnel':<10}{number(self.records(first))} {obj}"
        if verdicts is not None:
            line += f" → {number(verdicts['accept'])} accepted, {number(verdicts['reject'])} rejected"
        return line + f" · {number(failed)} failed"

    def attach(self, fetch: Fetch) -> None:
        """Read the workers' events from now on: `fetch(cursor)` -> the commits after it, the next cursor, and
        the shards in flight as (table, shard id, records done, records owed)."""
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
                    events, self._cursor, working = fetch(self._cursor)
                except Exception:  # the board is gone (Ray shutting down): back to listing the markers
                    self._fetch = None
                    events = None
            if fetch is not None and events is not None:
                for table, shard_id, stats in events:
                    if table in self.done and shard_id in self._wanted:
                        self._count(table, shard_id, stats)
                for shards in self.working.values():
                    shards.clear()
                for table, shard_id, done, owed in working:
                    if table in self.working and shard_id in self._wanted:
                        self.working[table][shard_id] = (done, owed)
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
        now = time.monotonic()
        for table, seen in self.done.items():
            if not final:  # the final listing adds shards found already done: not this run's rate
                self.rates[table].see(now, self.records(table))
            # A shard in flight counts for the share of its records done, so the bar and its ETA move
            # within a shard.
            partial = sum(d / n for d, n in self.working[table].values() if n > 0)
            self.progress.update(self.task_ids[table], completed=len(seen) + partial, info=self._info(table))
        if self.live:
            self.progress.refresh()
        if not self.live and (final or time.monotonic() - self._last_plain >= self._plain_interval()):
            self._last_plain = time.monotonic()
            elapsed = time.time() - self.since
            for table, stage in self.tables.items():
                line = f"{stage:<9} {len(self.done[table]):>6}/{len(self.shard_ids)} shards  {self._info(table)}"
                self.console.print(f"{line}  {elapsed:6.0f} s", highlight=False, soft_wrap=True)
            if self.labeling:
                self.console.print(self.funnel(), highlight=False, soft_wrap=True)

    def _plain_interval(self) -> float:
        """Seconds between plain snapshots: `plain_every` at first, then a tenth of the time the run has taken,
        at most `PLAIN_MOST_S`. A log of a run of days then holds a few thousand lines, not a snapshot every 10 s
        (2,500 lines an hour), and still shows within minutes that a run has stalled."""
        return min(max(self.plain_every, (time.time() - self.since) / 10), max(self.plain_every, PLAIN_MOST_S))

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
        for table, rate in self.rates.items():  # so the rate counts only this run's records
            rate.previous = (time.monotonic(), self.records(table))
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.poll(final=True)  # shards a worker found already done keep their earlier marker
        self.progress.stop()
