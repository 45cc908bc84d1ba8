"""Run a label job stage by stage in this process, without Ray: the worker logic on its own."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

from oval.config import RunConfig
from oval.datasets.listing import frame_table
from oval.pipeline.fingerprint import stage_fingerprints
from oval.pipeline.frames import commit_frames
from oval.pipeline.worker import ShardWorker
from oval.rundir import RunStore
from oval.stages import STAGES


def make_run(run_dir: Path, root: str, **overrides) -> RunConfig:
    values = {"dataset": "demo", "root": root, "run_dir": str(run_dir), "limit": 16, "shard_size": 8}
    values.update(overrides)
    return RunConfig.model_validate(values)


def run_serial(
    run: RunConfig, retry_failed: bool = False, watch: Callable[[ShardWorker], None] | None = None
) -> list[dict]:
    """Every stage over every shard, in order; `watch(worker)` may hook each stage's worker first."""
    store = RunStore.open(run.run_dir)
    fps = stage_fingerprints(run)
    shards = commit_frames(store, run, frame_table(run), fps["frames"]).shards
    outcomes = []
    for stage in STAGES:
        worker = ShardWorker(stage.name, run, fps, retry_failed)
        if watch is not None:
            watch(worker)
        outcomes += [worker.run_shard(s) for s in shards]
    return outcomes


def digests(run_dir: Path | str) -> dict[str, str]:
    """sha256 of every data and errors file of a run, keyed by its path inside the run."""
    run_dir = Path(run_dir)
    return {
        str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run_dir.rglob("*.parquet"))
    }
