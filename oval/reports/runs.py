"""Reading a run folder for reports: only complete, verified shards, and the config the run was made with.

Every file a report reads has been checked against its marker (size and sha256, the hash cached by size and
mtime in the run's `_commits/verified.json`), so a same-size file with one flipped verdict is found, not
counted. A complete run's `frames` and `annotations` are read from its compacted files while the run is in
the state they were made from (`oval.rundir.compact`): a few files instead of one per shard.

A run that is not complete is named by `incomplete()`; the CLI refuses to report over it unless
`--allow-partial` is given, and then says so on the report's first line.
"""

from __future__ import annotations

import contextlib
import glob
import os
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pyarrow.parquet as pq

from oval.rundir import RunConflict, RunDir, VerifyCache
from oval.rundir.compact import Compaction
from oval.rundir.layout import ERRORS


class ReportError(Exception):
    """A report cannot be made from its inputs; the message names the file and the problem."""


class PartialRun(ReportError):
    """A run a report reads is not complete: shards missing, stale or corrupt."""


_CACHES: dict[str, VerifyCache] = {}  # one verification cache per run in this process
_SNAPSHOT: dict[str, RunDir] | None = None  # set inside `one_snapshot()`
_BESIDE: tuple[ThreadPoolExecutor, list[RunDir]] | None = None  # set inside `checks_beside()`


class StaleCompaction(Exception):
    """A run changed since its compaction, found by the state check that ran beside a report (`checks_beside`)."""


@contextlib.contextmanager
def one_snapshot() -> Iterator[None]:
    """Inside, every `open_run` of a path returns the same `RunDir`: each marker is read once per report, and
    the shards a report reads are exactly the ones its completeness check saw."""
    global _SNAPSHOT
    outer, _SNAPSHOT = _SNAPSHOT, {} if _SNAPSHOT is None else _SNAPSHOT
    try:
        yield
    finally:
        _SNAPSHOT = outer


@contextlib.contextmanager
def checks_beside() -> Iterator[None]:
    """Inside, a compacted run's state check (`RunDir.compaction`: a stat of every marker and report shard file,
    seconds at paper scale) and each run's old-layout check run on threads while the report reads the compacted
    tables; `confirmed()` waits for the checks and says whether what was read stands. Leaving waits too."""
    global _BESIDE
    outer = _BESIDE
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="oval-run-state") as pool:
        _BESIDE = (pool, [])
        try:
            yield
        finally:
            _BESIDE = outer


def confirmed() -> bool:
    """Whether every run opened inside `checks_beside()` is still in the state it was compacted in (waits for the
    checks); False means a report made meanwhile must be made again (`forget()` first)."""
    return _BESIDE is None or all(rd.compaction_confirmed() for rd in _BESIDE[1])


def forget() -> None:
    """Open every run anew after `checks_beside()`: the snapshot's runs, with what they found, are dropped
    (verification caches stay)."""
    if _SNAPSHOT is not None:
        _SNAPSHOT.clear()


def open_run(run_dir: str) -> RunDir:
    if "://" not in run_dir and not os.path.isdir(run_dir):
        raise ReportError(f"{run_dir}: no such run directory")
    key = os.path.abspath(run_dir)
    if _SNAPSHOT is not None and key in _SNAPSHOT:
        return _SNAPSHOT[key]
    try:
        rd = RunDir.open(run_dir, _BESIDE[0] if _BESIDE is not None else None)
    except RunConflict as exc:
        raise ReportError(str(exc)) from exc
    if _BESIDE is not None:
        _BESIDE[1].append(rd)
    if _SNAPSHOT is not None:
        _SNAPSHOT[key] = rd
    return rd


def _cache(rd: RunDir) -> VerifyCache:
    cache = _CACHES.get(rd.store.root)
    if cache is None:
        cache = _CACHES[rd.store.root] = VerifyCache(rd.store)
    return cache


def run_compaction(rd: RunDir) -> Compaction | None:
    """The run's compacted tables when they are current and verify (`RunDir.compaction`, through this
    process's verification cache), else None."""
    cache = _cache(rd)
    record = rd.compaction(cache)
    cache.save()
    return record


def run_meta(run_dir: str) -> dict[str, Any]:
    """run.json of a run folder ({} for a folder made by another tool)."""
    rd = open_run(run_dir)
    return rd.run_file.model_dump() if rd.run_file else {}


def table_files(run_dir: str, table: str, folder: str | None = None, with_table: str | None = None) -> list[str]:
    """The verified Parquet files of `table`'s complete shards (current fingerprint, inputs unchanged).

    A folder without run.json (written by another tool) is read as it is: every `table/*.parquet`.
    `folder` picks another file set committed under the same markers (e.g. 'errors/judge'); `with_table`
    keeps only the shards where that table is complete too (frames of the shards that have annotations).
    """
    folder = folder or table
    rd = open_run(run_dir)
    if rd.run_file is None:
        files = sorted(glob.glob(os.path.join(glob.escape(run_dir), folder, "*.parquet")))
    else:
        if table not in rd.tables:
            raise ReportError(f"{run_dir}/run.json: the run has no table {table!r}")
        cache = _cache(rd)
        files = rd.files(table, cache, folder, with_table)
        cache.save()
    if not files:
        raise ReportError(f"{os.path.join(run_dir, folder)}: no complete shards (has the run finished?)")
    return files


PROPOSE, PROPOSALS = "propose", "proposals"  # the stage whose errors are failed images, and its table


def refuse_container_frames(run_dir: str, reader: str) -> None:
    """Stop an export whose `reader` (a COCO reader, a trainer) would open each image by its path, for a run
    whose images are frames inside container files: ScanNet's raw .sens holds every frame of a scene as JPEG
    bytes at an offset, and its image_path names the container. Such an export would name one .sens file
    for hundreds of images."""
    from oval.reports.db import report_connection
    from oval.reports.sample import has_column

    rd = open_run(run_dir)
    if rd.run_file is not None and "frames" not in rd.tables:
        return  # a run.json that records no frames table (one another tool wrote): no frame says where it is
    files = table_files(run_dir, "frames")
    con = report_connection(run_dir)
    if not has_column(con, files, "byte_offset"):
        return
    inside, example = con.execute(
        "SELECT count(*), any_value(image_path) FROM read_parquet(?, union_by_name = true) "
        "WHERE byte_offset IS NOT NULL",
        [files],
    ).fetchall()[0]
    if inside:
        raise ReportError(
            f"{run_dir}: {inside} of its images are frames inside container files (such as {example}), which "
            f"{reader} would open by path and cannot; extract the frames as image files (ScanNet's SensReader "
            "writes <scene>/color/<n>.jpg), label that layout, and export its run. `oval report view` and "
            "`oval golden export` read such frames in place"
        )


def failed_images(run_dir: str) -> int:
    """Images that failed in propose (undecodable, or the proposer's call failed) in the shards whose
    annotations are complete: they have no objects, so a per-image average must leave them out.

    Every propose error is one image. The count comes from the compaction record, or from the row counts
    the proposals markers keep for their error files: no error file is opened (at the paper's 40,625 shards
    that would cost seconds). A folder another tool wrote is counted from its `errors/propose/` files."""
    rd = open_run(run_dir)
    if rd.run_file is None:
        files = glob.glob(os.path.join(glob.escape(run_dir), ERRORS, PROPOSE, "*.parquet"))
        return sum(pq.ParquetFile(f).metadata.num_rows for f in files)
    if PROPOSALS not in rd.tables:
        return 0
    cache = _cache(rd)
    compacted = rd.compaction(cache)
    if compacted is not None and compacted.error_rows is not None and PROPOSALS in compacted.error_rows:
        cache.save()
        return compacted.error_rows[PROPOSALS]
    # A compaction record from before error_rows vouches that every shard is complete.
    shards = rd.shard_ids if compacted is not None else rd.coverage("annotations", cache).complete
    cache.save()
    return sum(marker.error_rows for s in shards if (marker := rd.current(PROPOSALS, s)) is not None)


def incomplete(run_dirs: list[str], verify: tuple[str, ...] = ("frames", "annotations")) -> list[str]:
    """One line per run that is not complete, naming how many shards of which tables are missing or corrupt.

    Every table must be current in every shard; the tables in `verify` (those reports read) are also checked
    by sha256."""
    lines = []
    for run_dir in run_dirs:
        rd = open_run(run_dir)
        if rd.run_file is None:
            continue  # another tool's folder: nothing to check it against
        if not rd.shard_ids:
            lines.append(f"{run_dir}: no frame shards committed")
            continue
        cache = _cache(rd)
        if rd.compaction(cache) is not None:  # complete when compacted, and unchanged since: no marker read
            cache.save()
            continue
        short = [c for t in rd.tables if (c := rd.coverage(t, cache if t in verify else None)).incomplete]
        cache.save()
        if short:
            lines.append(f"{run_dir}: " + "; ".join(c.describe() for c in short))
            lines += [f"  corrupt {line}" for c in short for line in c.corrupt[:5]]
    if lines and not confirmed():  # a run taken as complete beside these changed: say it all, from a new look
        raise StaleCompaction(", ".join(run_dirs))
    return lines


def require_complete(run_dirs: list[str], allow_partial: bool) -> list[str]:
    """[] for complete runs; else the lines saying what is missing, or `PartialRun` unless `allow_partial`."""
    lines = incomplete(run_dirs)
    if lines and not allow_partial:
        raise PartialRun("\n".join(lines))
    return lines


def anchor_method(run_dir: str) -> str | None:
    return run_meta(run_dir).get("config", {}).get("anchor", {}).get("method")


__all__ = [
    "PartialRun",
    "ReportError",
    "StaleCompaction",
    "anchor_method",
    "checks_beside",
    "confirmed",
    "failed_images",
    "forget",
    "incomplete",
    "one_snapshot",
    "open_run",
    "refuse_container_frames",
    "require_complete",
    "run_compaction",
    "run_meta",
    "table_files",
]
