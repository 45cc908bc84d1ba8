"""The label driver: resolve the run, list and commit frame shards, plan what is missing, run it, summarise.

Resume is the default: every invocation plans from what is on disk (markers and checksums), so after a
crash, a kill or a failed shard, running the same command again computes exactly what is missing.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import json
import os
import re
import sys
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa
from rich.console import Console

from oval.config import RunConfig, overlay_config
from oval.datasets import DatasetError, get_reader, image_root
from oval.datasets.exclusions import exclusion_patterns, is_excluded
from oval.datasets.sizes import SizeReader
from oval.datasets.subsample import subsample
from oval.ids import stable_hash
from oval.pipeline.fingerprint import fingerprint_inputs, stage_fingerprints
from oval.pipeline.progress import MarkerProgress
from oval.pipeline.quiet import native_stderr_to
from oval.pipeline.state import ShardState, shard_state
from oval.pipeline.summary import RunSummary, summarize
from oval.schemas import FrameRow, to_table
from oval.sharding import (
    RunStore,
    ShardCorrupt,
    commit_shard,
    failure_path,
    is_committed,
    marker_path,
    read_committed,
    read_failure,
    read_marker,
    remove_temp_files,
    shard_name,
    split_frames,
)
from oval.stages import STAGES

RUN_FILE = "run.json"
LOCK_FILE = ".lock"
# What a run directory is *for*: resuming into it with any of these changed would mix meanings.
IDENTITY_KEYS = ("dataset", "root", "proposer")
TABLES = [s.output_table for s in STAGES]
_SHARD_FILE = re.compile(r"_?shard-(\d{5})\.")  # data files and their `_`-prefixed markers


class RunConflict(Exception):
    """The run directory belongs to a different run, is in use, or is not a run directory."""


@dataclass
class Plan:
    states: dict[str, dict[int, ShardState]]  # stage -> shard -> what it needs
    corrupt: list[str] = field(default_factory=list)  # 'table/shard-N: why'; their markers are already dropped

    def pending(self, stage: str) -> list[int]:
        return [s for s, st in self.states[stage].items() if st.action != "skip"]

    @property
    def stages_to_run(self) -> list[str]:
        first = next((i for i, s in enumerate(STAGES) if self.pending(s.name)), None)
        return [] if first is None else [s.name for s in STAGES[first:]]

    @property
    def shards_to_run(self) -> list[int]:
        return sorted({s for stage in self.states for s in self.pending(stage)})


def check_identity(store: RunStore, run: RunConfig) -> None:
    previous = store.read_json(RUN_FILE)
    if previous is None:
        return
    old = previous.get("config", {})
    diffs = [f"{k}: {old.get(k)!r} -> {getattr(run, k)!r}" for k in IDENTITY_KEYS if old.get(k) != getattr(run, k)]
    if diffs:
        raise RunConflict(
            f"{store.path(RUN_FILE)}: this run directory was made for another run ({'; '.join(diffs)}); "
            "use a different --run-dir"
        )


FRAME_BATCH = 65_536  # frames converted to Arrow at a time while listing


def frame_table(run: RunConfig) -> pa.Table:
    """The frames to label, as one Arrow table: the reader's listing minus excluded scenes, subsampled,
    then limited.

    The listing streams through the filters into Arrow batches, so the driver holds the frames in columnar
    form (a few hundred bytes each, against 1-2 KB as Python dicts): about 0.5 GB for 1.3 M ScanNet frames
    with poses and intrinsics."""
    patterns = [
        p for ps in exclusion_patterns(run.dataset, run.root, run.exclude, run.exclude_defaults).values() for p in ps
    ]
    frames = iter(get_reader(run.dataset).frames(run.root))
    if patterns:
        frames = (f for f in frames if not is_excluded(f.get("scene"), patterns))
    frames = subsample(frames, run.frame_step, run.min_travel)
    if run.limit is not None:
        frames = itertools.islice(frames, run.limit)
    batches, chunk = [], []
    for f in frames:
        chunk.append(f)
        if len(chunk) == FRAME_BATCH:
            batches.append(to_table(FrameRow, chunk))
            chunk = []
    if chunk or not batches:
        batches.append(to_table(FrameRow, chunk))
    table = pa.concat_tables(batches)
    if not table.num_rows:
        raise DatasetError(f"dataset {run.dataset!r}: no frames under {run.root} (after exclusions and subsampling)")
    return table


def list_frames(run: RunConfig) -> list[dict[str, Any]]:
    """`frame_table` as rows, for callers that want a few frames as dicts."""
    return frame_table(run).to_pylist()


def _drop_shard(store: RunStore, table: str, shard_id: int) -> None:
    name = shard_name(shard_id)
    store.remove(marker_path(table, shard_id))
    store.remove(f"{table}/{name}.parquet")
    stage = next((s.name for s in STAGES if s.output_table == table), None)
    if stage:
        store.remove(f"errors/{stage}/{name}.parquet")
    store.remove(failure_path(table, shard_id))


def _existing_frames(store: RunStore, fingerprint: str) -> dict[int, list[str]]:
    """image ids of every frame shard committed under `fingerprint`, by shard."""
    out: dict[int, list[str]] = {}
    for entry in store.list_dir("frames"):
        match = _SHARD_FILE.match(entry)
        if not (match and entry.endswith(".done.json")):
            continue
        shard_id = int(match[1])
        marker = read_marker(store, "frames", shard_id)
        if marker and marker.get("fingerprint") == fingerprint:
            try:
                table = read_committed(store, f"frames/{shard_name(shard_id)}.parquet", marker)
            except ShardCorrupt:
                continue
            out[shard_id] = table.column("image_id").to_pylist()
    return out


def assign_shards(ids: list[str], existing: dict[int, list[str]], shard_size: int) -> list[list[int]]:
    """Positions in `ids` per shard, stable under growth: a frame already in a shard stays there, new frames
    fill new shards after the last one, so adding frames (or a scene that sorts first) never reshuffles done
    work."""
    where = {iid: s for s, shard_ids in existing.items() for iid in shard_ids}
    count = max(existing, default=-1) + 1
    shards: list[list[int]] = [[] for _ in range(count)]
    new = []
    for position, iid in enumerate(ids):
        s = where.get(iid)
        if s is None:
            new.append(position)
        else:
            shards[s].append(position)
    if count and not any(shards):  # nothing of the old listing is left: start over
        shards, count = [], 0
    shards += split_frames(new, shard_size)
    return shards


def commit_frames(store: RunStore, run: RunConfig, frames: pa.Table, fingerprint: str) -> list[int]:
    """Commit each frame shard whose content changed, and invalidate everything computed from it."""
    ids = frames.column("image_id").to_pylist()
    shards = assign_shards(ids, _existing_frames(store, fingerprint), run.shard_size)
    while shards and not shards[-1]:
        shards.pop()
    # One header reader for the whole plan; it reads only for shards being committed, so a resume reads none.
    with SizeReader(image_root(run.dataset, run.root), run.allow_outside_root) as sizes:
        for shard_id, positions in enumerate(shards):
            ids_hash = stable_hash(*(ids[i] for i in positions), length=32)
            marker = read_marker(store, "frames", shard_id)
            if (
                marker
                and marker["stats"].get("ids_hash") == ids_hash
                and is_committed(store, "frames", shard_id, fingerprint)
            ):
                continue
            for table in TABLES:
                _drop_shard(store, table, shard_id)
            rows = frames.take(positions).to_pylist()  # only a shard being committed becomes dicts
            sizes.fill(rows)
            table = to_table(FrameRow, rows)
            commit_shard(
                store,
                "frames",
                shard_id,
                fingerprint,
                {f"frames/{shard_name(shard_id)}.parquet": table},
                {"rows": len(rows), "ids_hash": ids_hash},
            )
    # Shards past the end (the frame list shrank) must not linger in any table.
    for table in ["frames", *TABLES]:
        for entry in store.list_dir(table):
            match = _SHARD_FILE.match(entry)
            if match and int(match[1]) >= len(shards):
                _drop_shard(store, table, int(match[1]))
    return list(range(len(shards)))


def plan(
    store: RunStore,
    run: RunConfig,
    shard_ids: list[int],
    fingerprints: dict[str, str],
    retry_failed: bool = False,
    deep: bool = True,
) -> Plan:
    """What each (stage, shard) needs, from the markers and (with `deep`) the sha256 of every committed file.

    A corrupt file loses its marker here, so it is recomputed and no worker trusts it on a size match; a
    shard made under another fingerprint is deleted with its errors.
    Files are hashed on a thread pool: hashing releases the GIL, and on object storage the reads overlap.
    """
    stages = [cls(run) for cls in STAGES]

    def one(shard_id: int) -> tuple[int, dict[str, ShardState], list[str]]:
        states, corrupt = {}, []
        for stage in stages:
            state = shard_state(store, stage, shard_id, fingerprints, retry_failed, deep)
            if state.corrupt:
                corrupt.append(f"{stage.output_table}/{shard_name(shard_id)}: {state.reason}")
                store.remove(marker_path(stage.output_table, shard_id))
            elif state.stale:
                # Superseded by a new config: removed now, so a table never holds two configs' rows, even
                # while (or if) the recomputation is interrupted.
                _drop_shard(store, stage.output_table, shard_id)
            states[stage.name] = state
        return shard_id, states, corrupt

    result = Plan(states={s.name: {} for s in stages})
    with ThreadPoolExecutor(max_workers=8) as pool:
        for shard_id, states, corrupt in pool.map(one, shard_ids):
            for name, state in states.items():
                result.states[name][shard_id] = state
            result.corrupt.extend(corrupt)
    return result


def has_failures(store: RunStore, shard_id: int, fingerprints: dict[str, str]) -> bool:
    """True if any stage of the shard recorded failed records or failed as a whole (the `--failed-only` set)."""
    for stage in STAGES:
        table = stage.output_table
        marker = read_marker(store, table, shard_id)
        if marker and marker.get("fingerprint") == fingerprints[table] and marker["stats"].get("errors", 0) > 0:
            return True
        failure = read_failure(store, table, shard_id)
        if failure and failure.get("fingerprint") == fingerprints[table]:
            return True
    return False


def write_run_file(store: RunStore, run: RunConfig, fingerprints: dict[str, str], shard_ids: list[int]) -> None:
    payload = {**fingerprint_inputs(run), "fingerprints": fingerprints, "shards": len(shard_ids)}
    store.write_bytes_atomic(RUN_FILE, json.dumps(payload, indent=1).encode())


def load_run(run_dir: str, config_file: str | None = None) -> RunConfig:
    """The config a run directory was made with (its run.json), with a config file's values on top."""
    if "://" not in run_dir and not os.path.isdir(run_dir):
        raise RunConflict(f"{run_dir}: no such run directory")
    data = RunStore.open(run_dir).read_json(RUN_FILE)
    if not data or "config" not in data:
        raise RunConflict(f"{run_dir}/{RUN_FILE}: missing or unreadable; is this an OVAL run directory?")
    # The directory given wins over the stored one, so a run moved elsewhere still resumes in place.
    where = run_dir if "://" in run_dir else os.path.abspath(run_dir)
    return overlay_config({**data["config"], "run_dir": where}, config_file)


@contextlib.contextmanager
def run_lock(store: RunStore) -> Iterator[None]:
    """One writer per local run directory: a second `oval label` on it fails at once instead of racing."""
    if not store.is_local:
        yield  # object stores have no locks; run one driver per run directory (see the README)
        return
    fd = os.open(os.path.join(store.root, LOCK_FILE), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise RunConflict(f"{store.root}: another oval process is writing to this run directory") from exc
        yield
    finally:
        os.close(fd)  # closing releases the lock, also when the process is killed


def _frame_shards(store: RunStore, run: RunConfig, fingerprints: dict[str, str], reuse: bool) -> list[int]:
    if reuse:  # resume: the frame list is already committed, so the dataset need not be listed again
        previous = store.read_json(RUN_FILE) or {}
        ids = list(range(previous.get("shards", 0)))
        if ids and all(is_committed(store, "frames", s, fingerprints["frames"]) for s in ids):
            return ids
    return commit_frames(store, run, frame_table(run), fingerprints["frames"])


def label(
    run: RunConfig,
    console: Console | None = None,
    retry_failed: bool = False,
    failed_only: bool = False,
) -> RunSummary:
    """Label a dataset into `run.run_dir`, computing whatever is not committed yet.

    `retry_failed` also retries the records (and shards) that failed before; `failed_only` does only that.
    """
    from oval.pipeline.execute import run_stages

    console = console or Console(stderr=True)
    started = time.perf_counter()
    store = RunStore.open(run.run_dir)
    with run_lock(store):
        check_identity(store, run)
        remove_temp_files(store)
        fingerprints = stage_fingerprints(run)
        shard_ids = _frame_shards(store, run, fingerprints, reuse=retry_failed)
        write_run_file(store, run, fingerprints, shard_ids)
        candidates = [s for s in shard_ids if has_failures(store, s, fingerprints)] if failed_only else shard_ids
        work = plan(store, run, candidates, fingerprints, retry_failed or failed_only)
        for problem in work.corrupt:
            console.print(f"[yellow]recomputing {problem}[/yellow]")
        if work.stages_to_run:
            tables = {s.output_table: s.name for s in STAGES if s.name in work.stages_to_run}
            # Ray's native log goes beside the run when it is local; a run on object storage logs to the temp dir.
            log_dir = os.path.join(store.root, "logs") if store.is_local else tempfile.gettempdir()
            log_path = os.path.join(log_dir, "ray.log")
            with native_stderr_to(log_path) as terminal:
                live = (
                    Console(file=terminal, force_terminal=console.is_terminal, width=console.width)
                    if console.file is sys.stderr
                    else console
                )
                with MarkerProgress(store, tables, fingerprints, shard_ids, live, work.shards_to_run):
                    run_stages(run, fingerprints, work.stages_to_run, work.shards_to_run, retry_failed or failed_only)
        return summarize(
            store, shard_ids, fingerprints, time.perf_counter() - started, work.shards_to_run, len(work.corrupt)
        )
