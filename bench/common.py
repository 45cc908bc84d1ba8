"""What the benchmark's parts share: where they work, the demo data, the zero-cost label run and its
per-stage CPU, photo-like frames, the tests' S3 server, and the machine's busy time."""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

HERE = Path(__file__).parent
TMP = HERE / "tmp"
# The benchmark runs the tests' own loopback servers (tests/s3_server.py, tests/adapters/loopback.py).
sys.path.insert(0, str(HERE.parent))
ROOT = Path("data/demo")
# Model calls per unit of each stage, as the real adapters make them (README "Real models").
CALLS = {
    "propose": (
        "image",
        "sparse: 1 detector call per image; dense: 1 encoder call per image, 1 decoder call per point",
    ),
    "anchor": ("object", "none"),
    "describe": ("object", "1 captioner + 1 condenser call per object, plus re-asks"),
    "judge": ("object", "1 VLM call per object (judge.per_image packs an image's objects into one)"),
    "pools": ("object", "at most 1 LLM call per object (one per distinct label per worker)"),
    "annotate": ("object", "none"),
}


def readable_markers(run_dir: Path, table: str) -> list:
    """The readable commit markers of a table (through the run-directory module, never by path)."""
    from oval.rundir import Markers, RunStore

    if not run_dir.exists():
        return []
    return Markers(RunStore.open(str(run_dir), create=False)).readable([table])


def project(run_dir: Path, frame: str, proposer: str) -> list[dict[str, Any]]:
    """OVAL's own CPU time per stage per unit, from the CPU time the zero-cost run's workers recorded in their
    markers; the rendering (`bench/report.py`) scales it to the paper's images and objects."""
    from oval.stages import STAGES

    rows = []
    for stage in STAGES:
        markers = [m.model_dump() for m in readable_markers(run_dir, stage.output_table)]
        cpu = sum(m["stats"].get("cpu_seconds", 0.0) for m in markers)
        unit, calls = CALLS[stage.name]
        key = "images" if unit == "image" else "objects"
        n = sum(m["stats"].get(key, 0) for m in markers)
        rows.append(
            {
                "stage": stage.name,
                "frame": frame,
                "proposer": proposer,
                "cpu_ms_per_unit": round(1000 * cpu / n, 3),
                "unit": unit,
                "units": n,
                "model_calls": calls,
            }
        )
    return rows


def zero_cost_config(values: dict[str, Any], run_dir: Path, fuse: tuple[str, ...] = ()) -> Any:
    """A label run with the instant fakes and the overhead part's resources, into a fresh `run_dir`; the
    stages in `fuse` run in the pool before them (`resources.fuse`), with no resources of their own."""
    from oval.config import build_config

    shutil.rmtree(run_dir, ignore_errors=True)
    # Two describe actors (the encoding-heavy stage), one of each other stage: 2.0 CPUs reserved.
    resources: dict[str, Any] = {
        s: {"concurrency": 1, "num_cpus": 0.2} for s in ("propose", "anchor", "judge", "pools", "annotate")
    }
    resources["describe"] = {"concurrency": 2, "num_cpus": 0.5}
    for stage in fuse:
        del resources[stage]
    if fuse:
        resources["fuse"] = list(fuse)
    return build_config({**values, "run_dir": str(run_dir), "fake": {"instant": True}, "resources": resources})


def timed_label(run: Any) -> float:
    """Wall seconds of `oval label` for `run` (its output to /dev/null)."""
    from oval.pipeline.run import label

    started = time.perf_counter()
    label(run, Console(file=open(os.devnull, "w")))
    return time.perf_counter() - started


def stop_ray() -> None:
    """Shut down the Ray instance an earlier label run in this process started, so that the next run's time
    includes Ray's start as a user's `oval label` does."""
    import ray

    if ray.is_initialized():
        ray.shutdown()


def first_commit_s(run_dir: Path, since: float) -> float:
    """Seconds from `since` (a Unix time) to the run's first committed propose shard: Ray's start, the actors'
    start and one shard of work."""
    return min(m.committed_at for m in readable_markers(run_dir, "proposals")) - since


def photo_frame(w: int, h: int, seed: int = 0) -> np.ndarray:
    """A photo-like frame: gradients, edges and sensor noise (PNG cannot shrink it much, as with real ones)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.dstack([xx * 255 // w, yy * 255 // h, ((xx // 97 + yy // 61) % 2) * 180 + 30])
    return np.clip(base + rng.integers(-12, 13, base.shape), 0, 255).astype(np.uint8)


def object_masks(w: int, h: int, n: int, seed: int = 0) -> list[np.ndarray]:
    """Disks whose area fractions are log-uniform from 0.1% to 40% of the frame."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    masks = []
    for fraction in np.exp(rng.uniform(np.log(0.001), np.log(0.4), n)):
        r = np.sqrt(fraction * w * h / np.pi)
        cx, cy = rng.uniform(r / 2, w - r / 2), rng.uniform(r / 2, h - r / 2)
        masks.append((xx - cx) ** 2 + (yy - cy) ** 2 < r**2)
    return masks


def s3_server() -> Any:
    """moto's S3 server on loopback with a count of its requests (the one the tests use)."""
    from tests.s3_server import S3Server

    server = S3Server().start()
    os.environ.update(server.settings())
    return server


def fmt_requests(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none"


def peak_rss_mib() -> float:
    """This process's peak resident set (VmHWM). Not `getrusage`'s ru_maxrss: a child started by fork and
    exec (multiprocessing's spawn, subprocess) inherits its parent's RSS at the fork as its ru_maxrss, so a
    worker of a 1 GB bench process would report at least 1 GB whatever it used."""
    with open("/proc/self/status") as f:
        kib = next(line for line in f if line.startswith("VmHWM:")).split()[1]
    return int(kib) / 1024


def machine_busy_s() -> float:
    """CPU-seconds this machine has been busy (all processes: user, nice, system, irq), from /proc/stat.
    On an otherwise idle machine a delta is the CPU of whatever ran in between, Ray's processes included."""
    fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def commit_made_shard(store: Any, shard: int, frames: Any, annotations: Any, no_errors: Any) -> None:
    """One shard of a run a part made itself, committed as a run leaves it: its frames, then each stage's
    table (a marker, a data file and an errors file each, recording its inputs). Reports never read the stage
    tables' rows, but list their marker folders (the run's state) and every folder of the run (the old-layout
    check): a run of two tables would be the easier layout."""
    from oval.rundir import commit_shard, data_file, errors_file
    from oval.stages import STAGES

    frame_files = {data_file("frames", shard): frames}
    shas = {"frames": commit_shard(store, "frames", shard, "fp-frames", frame_files, {"rows": frames.num_rows})}
    object_ids = annotations.select(["object_id"])
    for stage in STAGES:
        table = stage.output_table
        rows = {"annotations": annotations, "proposals": frames}.get(table, object_ids)
        files = {data_file(table, shard): rows, errors_file(stage.name, shard): no_errors}
        inputs = {t: shas[t].data_sha for t in ("frames", *stage.reads)}
        shas[table] = commit_shard(store, table, shard, f"fp-{table}", files, {"rows": rows.num_rows}, inputs)


def made_fingerprints() -> dict[str, str]:
    """The fingerprints `commit_made_shard` commits under, for the run's record."""
    from oval.stages import STAGES

    return {"frames": "fp-frames", **{stage.output_table: f"fp-{stage.output_table}" for stage in STAGES}}


def write_run_record(store: Any, config: dict[str, Any], fingerprints: dict[str, str], shards: int) -> None:
    """The run.json of a run directory a part made itself (committed shards, no label run behind them)."""
    from oval.rundir import RunFile

    record = RunFile(oval_version="bench", config=config, fingerprints=fingerprints, shards=shards)
    store.write_bytes_atomic("run.json", record.model_dump_json().encode())
