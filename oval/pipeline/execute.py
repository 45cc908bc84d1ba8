"""The only module that imports Ray: stages become Ray Data actor pools chained over shard ids; mixture
shards and the judge ablation's variants are Ray tasks (`run_tasks`).

Ray Data's streaming executor overlaps stages across shards (shard 7 in describe while shard 9 is in
propose), applies backpressure so memory stays flat, retries tasks lost with a worker, and places actors
by their declared CPU/GPU resources. Each row is a shard id; the data itself moves through the run
directory under the commit protocol, so a retried task rewrites the same files and never duplicates.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
from collections.abc import Callable, Iterator
from typing import Any

import cv2
import numpy as np

from oval.config import RunConfig
from oval.pipeline.worker import ShardWorker

log = logging.getLogger(__name__)


def cluster_warning(address: str, env: os._Environ[str] | dict[str, str]) -> str | None:
    """Why connecting to `address` is unsafe, if it is: Ray lets any client that reaches it run code."""
    if env.get("RAY_AUTH_MODE") != "token":
        return f"connecting to Ray at {address} without RAY_AUTH_MODE=token: anyone reaching it can run code"
    return None


class RayUnreachable(ValueError):
    """Nothing answers at the Ray address a run was given: a usage error (exit 2)."""


def check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """Refuse a `host:port` (or `ray://host:port`) address nothing listens at. `ray.init` retries such an
    address for minutes, its warnings going to the run's Ray log, while the progress bars stand at zero; `auto`
    and other schemes are left to Ray."""
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or "://" in target or not host:
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayUnreachable(
            f"Ray at {address}: nothing answers there ({exc.strerror or exc}); start Ray on that machine (`ray "
            f"start --head --port={port}`), or give another address with --ray-address"
        ) from exc


def init_ray(address: str | None) -> None:
    import ray

    for name in ("ray", "ray.data", "ray.data._internal"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if ray.is_initialized():
        return
    address = address or os.environ.get("RAY_ADDRESS")
    quiet = {"log_to_driver": False, "logging_level": logging.ERROR, "configure_logging": True}
    if address:
        check_reachable(address)
        warning = cluster_warning(address, os.environ)
        if warning:
            log.warning(warning)
        ray.init(address=address, **quiet)
    else:
        # Local instance: loopback only, no dashboard (Ray lets any client run arbitrary code).
        ray.init(include_dashboard=False, _node_ip_address="127.0.0.1", **quiet)
    for name in ("ray", "ray.data", "ray.data._internal"):  # ray.init reconfigures its loggers
        logging.getLogger(name).setLevel(logging.ERROR)


class _StageActor:
    """Ray Data callable class: builds its stages and their adapters once per actor.

    An actor runs one stage, or several fused ones (`resources.fuse`) shard by shard, one after the other,
    sharing the shard's decoded images. Each row is a shard id and the problems met on it so far
    (`problems`, one line each, newline-joined): machine faults and fenced commits travel with the row to
    the driver, which reports them once."""

    def __init__(
        self,
        stage_names: list[str],
        run_json: str,
        fingerprints: dict[str, str],
        retry_failed: bool,
        epoch: int | None,
        board: Any = None,
    ) -> None:
        run = RunConfig.model_validate_json(run_json)
        # OpenCV sizes its thread pool to the machine, not to the CPUs Ray reserved for this worker (its
        # pthreads backend ignores the OMP_NUM_THREADS Ray sets): every resize, erode and distance transform of
        # every worker would run on as many threads as the node has cores, on cores reserved for others.
        cv2.setNumThreads(max(1, int(run.resources.pool(stage_names[0]).num_cpus)))
        self.workers = [ShardWorker(name, run, fingerprints, retry_failed, epoch) for name in stage_names]
        if board is not None:  # fire and forget: the driver reads the board, the worker never waits on it
            for worker in self.workers:
                worker.on_commit = lambda table, shard_id, stats: board.committed.remote(table, shard_id, stats)
                worker.on_progress = lambda table, shard_id, done, total: board.progress.remote(
                    table, shard_id, done, total
                )

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        problems = []
        for shard_id, before in zip(batch["shard_id"], batch["problems"], strict=True):
            lines = [str(before)] if before else []
            images: dict[str, Any] = {}  # this shard's decoded images, shared by the fused stages
            for worker in self.workers:
                outcome = worker.run_shard(int(shard_id), images)
                line = {"fault": outcome.get("fault"), "fenced": outcome["reason"]}.get(outcome["action"])
                if line:
                    lines.append(f"{outcome['action']}: {line}")
            problems.append("\n".join(lines))
        return {"shard_id": batch["shard_id"], "problems": np.array(problems, dtype=object)}


def stage_pools(run: RunConfig, stage_names: list[str]) -> list[list[str]]:
    """`stage_names` (in pipeline order) grouped into the worker pools that run them: a fused stage joins the
    pool before it (`resources.fuse`); a run that starts at a fused stage gives it the pool it joins."""
    pools: list[list[str]] = []
    for name in stage_names:
        if pools and run.resources.pool_of(name) == run.resources.pool_of(pools[-1][0]):
            pools[-1].append(name)
        else:
            pools.append([name])
    return pools


def quiet_data_context() -> None:
    """Ray Data draws no progress bars and prints no plans: OVAL draws its own progress from the markers."""
    import ray.data

    ctx = ray.data.DataContext.get_current()
    ctx.enable_progress_bars = False
    ctx.print_on_execution_start = False
    ctx.verbose_stats_logs = False


def run_tasks(fn: Callable[..., Any], calls: dict[str, tuple[Any, ...]], num_cpus: float) -> Iterator[tuple[str, Any]]:
    """`fn(*args)` for each named call as a Ray task, all submitted at once (Ray queues them by their CPUs);
    yields (name, result) in the order of `calls`. A task whose worker dies is retried by Ray; an exception
    raised by `fn` is raised here as itself, so a command prints its one-line message (Ray's error, with
    the worker's traceback, is its `__cause__`). Ray must be initialised (`init_ray`)."""
    import ray

    task = ray.remote(num_cpus=num_cpus)(fn)
    refs = {name: task.remote(*args) for name, args in calls.items()}
    for name, ref in refs.items():
        try:
            result = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception) and not isinstance(cause, ray.exceptions.RayError):
                raise cause from exc
            raise
        yield name, result


def run_stages(
    run: RunConfig,
    fingerprints: dict[str, str],
    stage_names: list[str],
    shard_ids: list[int],
    retry_failed: bool = False,
    epoch: int | None = None,
    progress: Any = None,
) -> list[str]:
    """Run `stage_names` in order over `shard_ids` on Ray; returns when every shard went through all, with
    the machine faults and fenced commits met on the way ('fault: ...' / 'fenced: ...', one per line).

    A shard that fails inside a stage is recorded by the worker (not raised), so one bad shard never stops
    the run. An actor whose process dies is restarted and its task retried (Ray Data's actor-pool defaults,
    max_restarts=-1 and max_task_retries=-1, which tests/pipeline/test_faults.py relies on); the commit
    protocol makes the second attempt rewrite the same files.
    """
    import ray
    import ray.data

    from oval.pipeline.board import ProgressBoard

    init_ray(run.ray_address)
    quiet_data_context()
    board = None
    if progress is not None:  # `progress.attach(fetch)`: the live display reads the workers' commit events
        board = ray.remote(num_cpus=0)(ProgressBoard).remote()
        progress.attach(lambda cursor: ray.get(board.since.remote(cursor)))
    rows = [{"shard_id": s, "problems": ""} for s in shard_ids]
    ds = ray.data.from_items(rows, override_num_blocks=max(1, len(shard_ids)))
    run_json = run.model_dump_json()
    for names in stage_pools(run, stage_names):
        res = run.resources.pool(names[0])
        ds = ds.map_batches(
            _StageActor,
            fn_constructor_kwargs={
                "stage_names": names,
                "run_json": run_json,
                "fingerprints": fingerprints,
                "retry_failed": retry_failed,
                "epoch": epoch,
                "board": board,
            },
            batch_size=1,
            # Several shards in flight: threads in one actor (true multi-threading, which Ray Data allows
            # only when asked); Ray Data queues twice max_concurrency tasks per actor by default.
            compute=ray.data.ActorPoolStrategy(
                size=res.concurrency, enable_true_multi_threading=res.shards_in_flight > 1
            ),
            num_cpus=res.num_cpus,
            num_gpus=res.num_gpus or None,
            **({"max_concurrency": res.shards_in_flight} if res.shards_in_flight > 1 else {}),
        )
    problems = []
    try:
        for row in ds.iter_rows():
            problems += [line for line in str(row["problems"]).splitlines() if line]
    finally:
        if progress is not None:
            progress.detach()
        if board is not None:
            # Its handle lives on in Ray Data's copies of the stage actors' arguments, so going out of scope
            # here does not end it: on a Ray that outlives the run (a cluster's, a notebook's, the tests'
            # session) every run would leave one more worker process behind. Best effort: where Ray itself has
            # gone (a machine fault), so has the board, and the fault is what the run must report.
            with contextlib.suppress(Exception):
                ray.kill(board)
    return problems
