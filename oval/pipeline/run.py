"""The label driver: resolve the run, list and commit frame shards, find pending work, run it, summarise."""

from __future__ import annotations

import json
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Any

from rich.console import Console

from oval.config import RunConfig
from oval.datasets import DatasetError, get_reader
from oval.ids import stable_hash
from oval.pipeline.fingerprint import fingerprint_inputs, stage_fingerprints
from oval.pipeline.progress import MarkerProgress
from oval.pipeline.quiet import native_stderr_to
from oval.pipeline.summary import RunSummary, summarize
from oval.schemas import FrameRow, to_table
from oval.sharding import RunStore, commit_shard, is_committed, marker_path, read_marker, shard_name, split_frames
from oval.stages import STAGES

RUN_FILE = "run.json"
# What a run directory is *for*: resuming into it with any of these changed would mix meanings.
IDENTITY_KEYS = ("dataset", "root", "proposer")
TABLES = [s.output_table for s in STAGES]
_SHARD_FILE = re.compile(r"_?shard-(\d{5})\.")  # data files and their `_`-prefixed markers


class RunConflict(Exception):
    """The run directory belongs to a different dataset, root or proposer."""


@dataclass
class Plan:
    pending: dict[str, list[int]]  # table -> shards not committed under its current fingerprint

    @property
    def stages_to_run(self) -> list[str]:
        first = next((i for i, s in enumerate(STAGES) if self.pending[s.output_table]), None)
        return [] if first is None else [s.name for s in STAGES[first:]]

    @property
    def shards_to_run(self) -> list[int]:
        return sorted({s for ids in self.pending.values() for s in ids})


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


def list_frames(run: RunConfig) -> list[dict[str, Any]]:
    frames = list(get_reader(run.dataset).frames(run.root))
    if run.limit is not None:
        frames = frames[: run.limit]
    if not frames:
        raise DatasetError(f"dataset {run.dataset!r}: no frames under {run.root}")
    return frames


def _drop_shard(store: RunStore, table: str, shard_id: int) -> None:
    name = shard_name(shard_id)
    store.remove(marker_path(table, shard_id))
    store.remove(f"{table}/{name}.parquet")
    stage = next((s.name for s in STAGES if s.output_table == table), None)
    if stage:
        store.remove(f"errors/{stage}/{name}.parquet")


def commit_frames(store: RunStore, run: RunConfig, frames: list[dict[str, Any]], fingerprint: str) -> list[int]:
    """Commit each frame shard whose content changed, and invalidate everything computed from it."""
    shards = split_frames(frames, run.shard_size)
    for shard_id, rows in enumerate(shards):
        ids_hash = stable_hash(*(r["image_id"] for r in rows), length=32)
        marker = read_marker(store, "frames", shard_id)
        if (
            marker
            and marker["stats"].get("ids_hash") == ids_hash
            and is_committed(store, "frames", shard_id, fingerprint)
        ):
            continue
        for table in TABLES:
            _drop_shard(store, table, shard_id)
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


def plan(store: RunStore, shard_ids: list[int], fingerprints: dict[str, str]) -> Plan:
    # Shallow check here (sizes); each worker re-checks its shard's sha256 before trusting it.
    pending = {t: [s for s in shard_ids if not is_committed(store, t, s, fingerprints[t], deep=False)] for t in TABLES}
    return Plan(pending=pending)


def write_run_file(store: RunStore, run: RunConfig, fingerprints: dict[str, str], shard_ids: list[int]) -> None:
    payload = {**fingerprint_inputs(run), "fingerprints": fingerprints, "shards": len(shard_ids)}
    store.write_bytes_atomic(RUN_FILE, json.dumps(payload, indent=1).encode())


def label(run: RunConfig, console: Console | None = None) -> RunSummary:
    """Label a dataset into `run.run_dir`, resuming whatever an earlier invocation left undone."""
    from oval.pipeline.execute import run_stages

    console = console or Console(stderr=True)
    started = time.perf_counter()
    store = RunStore.open(run.run_dir)
    check_identity(store, run)
    fingerprints = stage_fingerprints(run)
    frames = list_frames(run)
    shard_ids = commit_frames(store, run, frames, fingerprints["frames"])
    write_run_file(store, run, fingerprints, shard_ids)
    work = plan(store, shard_ids, fingerprints)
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
            with MarkerProgress(store, tables, fingerprints, shard_ids, live):
                run_stages(run, fingerprints, work.stages_to_run, work.shards_to_run)
    return summarize(store, shard_ids, fingerprints, time.perf_counter() - started, work.shards_to_run)
