"""`make bench` part `review`: `oval report view`, `oval golden export` and `oval export coco` on a run of
the paper's size, and `oval export labelstudio` on one a tenth of it.

The first two show a few dozen images; the run they sample from holds the paper's 10.7 M sparse objects.
The export writes every accepted one. The run is made here: annotations of every column on the demo's
real images (so the pages draw pictures), repeated under new image and object ids, with ~80-character
descriptions and ~126-character reasons, committed in shards and compacted as `oval label` leaves a
complete run. The same commands on a run 100 times smaller are the reference for memory: what the two
samplers hold should not grow with the run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from bench.common import ROOT, TMP, commit_made_shard, made_fingerprints, write_run_record
from bench.results import PartResults

GENERATOR = 2  # bump when the made run changes, so a later `make bench` makes it again


def _made_run(run_dir: Path, shards: int, rows: int, images: int) -> float:
    """A compacted run of `shards` x `rows` objects on `images` images a shard. Returns the seconds it took."""
    import pyarrow.compute as pc

    from oval.datasets.demo import ensure_demo_dataset
    from oval.rundir import RunDir, RunStore
    from oval.rundir.compact import compact
    from oval.schemas import TABLES, ErrorRow, arrow_schema, to_table
    from oval.text import reason_key

    started = time.perf_counter()
    ensure_demo_dataset(str(ROOT))
    demo = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "images").rglob("*.png"))
    shutil.rmtree(run_dir, ignore_errors=True)
    store = RunStore.open(str(run_dir))
    rng = np.random.default_rng(0)
    words = np.array([f"{a}{b}" for a in ("gr", "bl", "st", "tr", "pl", "cr") for b in ("ey", "ack", "one", "ain")])
    vocab = np.array([f"{a} {b}" for a in words for b in words])
    no_errors = to_table(ErrorRow, [])
    ann_schema, frame_schema = arrow_schema(TABLES["annotations"]), arrow_schema(TABLES["frames"])

    def pick(n: int) -> pa.Array:
        return pa.array(words[rng.integers(0, len(words), n)])

    def sentence(*parts: str | pa.Array) -> pa.Array:
        return pc.binary_join_element_wise(*(pa.scalar(p) if isinstance(p, str) else p for p in parts), "")

    for s in range(shards):
        image_ids = [f"{s:06d}{i:04d}{'0' * 6}" for i in range(images)]
        paths = [demo[(s * images + i) % len(demo)] for i in range(images)]
        on = rng.integers(0, images, rows)
        verdict = np.where(rng.random(rows) < 0.7, "accept", "reject")
        label = vocab[rng.integers(0, len(vocab), rows)]
        reason = sentence(
            pa.array(np.where(verdict == "accept", "The point lies on the ", "The point falls on the ")),
            pick(rows), " part of the ", pick(rows), ", which is ", pick(rows), ", not the ", pa.array(label),
            " the label names; it is ", pick(rows), ".",
        )  # fmt: skip
        x0, y0 = rng.integers(0, 900, rows), rng.integers(0, 900, rows)
        x1, y1 = x0 + rng.integers(5, 100, rows), y0 + rng.integers(5, 100, rows)
        columns = {
            "dataset": ["demo"] * rows,
            "image_id": [image_ids[i] for i in on],
            "image_path": [paths[i] for i in on],
            "object_id": [f"{s:06d}{k:05d}{'0' * 5}" for k in range(rows)],
            "proposer": ["sparse"] * rows,
            "width": [640] * rows,
            "height": [480] * rows,
            "anchor_x": (x0 + x1) // 2,
            "anchor_y": (y0 + y1) // 2,
            "label": label.tolist(),
            "description": sentence(
                "A ",
                pick(rows),
                " ",
                pa.array(label),
                " with a ",
                pick(rows),
                " surface, next to the ",
                pick(rows),
                " ",
                pick(rows),
                ".",
            ),  # fmt: skip
            "verdict": verdict.tolist(),
            "reason": reason,
            "reason_key": [
                reason_key(r) if v == "reject" else None for r, v in zip(reason.to_pylist(), verdict, strict=True)
            ],
            "score": rng.random(rows),
            "area_fraction": rng.random(rows) * 0.05,
            "box_x0": x0,
            "box_y0": y0,
            "box_x1": x1,
            "box_y1": y1,
            "hard_negatives": [[]] * rows,
            "synonyms": [[]] * rows,
            "distractors": [[]] * rows,
        }
        ann = pa.table({f.name: columns[f.name] for f in ann_schema}, schema=ann_schema)
        frames = pa.table(
            {f.name: {"dataset": ["demo"] * images, "image_id": image_ids, "image_path": paths,
                      "width": [640] * images, "height": [480] * images}.get(f.name, [None] * images)
             for f in frame_schema},
            schema=frame_schema,
        )  # fmt: skip
        commit_made_shard(store, s, frames, ann, no_errors)
    write_run_record(
        store,
        {"dataset": "demo", "proposer": "sparse", "root": str(ROOT.resolve())},
        made_fingerprints(),
        shards,
    )
    rd = RunDir.open(str(run_dir))
    compact(rd.store, rd.tables, {t: [rd.current(t, s) for s in rd.shard_ids] for t in rd.tables})
    return time.perf_counter() - started


def _run_of(name: str, shards: int, rows: int, images: int) -> tuple[Path, float]:
    run_dir = TMP / name
    made_as = json.dumps({"generator": GENERATOR, "shards": shards, "rows": rows, "images": images})
    stamp = run_dir / "bench-made-as.json"
    if stamp.exists() and stamp.read_text() == made_as:
        return run_dir, json.loads((run_dir / "bench-made-in.json").read_text())
    made = _made_run(run_dir, shards, rows, images)
    (run_dir / "bench-made-in.json").write_text(json.dumps(made))
    stamp.write_text(made_as)
    return run_dir, made


def _command(*args: str) -> tuple[float, float]:
    """(seconds, peak RSS in MiB) of `oval ARGS` as a user runs it, in a new process; its peak is read from
    /proc while it runs (VmHWM never falls, so the last reading is its peak to within the polling interval)."""
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "oval.cli.main", *args], stdout=subprocess.DEVNULL)
    peak = 0.0
    while proc.poll() is None:
        try:
            with open(f"/proc/{proc.pid}/status") as f:
                peak = max(peak, int(next(line for line in f if line.startswith("VmHWM:")).split()[1]) / 1024)
        except (OSError, StopIteration):
            pass
        time.sleep(0.02)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise RuntimeError(f"oval {' '.join(args)}: exit {proc.returncode}")
    return wall, peak


def run(shards: int = 1_000, rows: int = 10_684, images: int = 1_300) -> PartResults:
    """The two commands on 1,000 shards x 10,684 objects (10.7 M on 1.3 M images) and on 10 shards. The
    paper's layout has 40,625 shards; these commands read the compacted tables, and committing 40 times the
    shards would take this part from minutes to an hour (the part `reports` measures that layout)."""
    results = PartResults("review")
    big, made = _run_of("review-run", shards, rows, images)
    small, _ = _run_of("review-run-small", shards // 100, rows, images)
    out = TMP / "review-out"
    measured = {}
    for name, run_dir in (("big", big), ("small", small)):
        shutil.rmtree(out, ignore_errors=True)
        view = _command("report", "view", str(run_dir), "--images", "24", "--out", str(out / "view.html"))
        golden = _command("golden", "export", str(run_dir), "--out", str(out / "golden"), "--images", "100")
        coco = _command("export", "coco", str(run_dir), "--out", str(out / "labels.json"))
        size = (out / "labels.json").stat().st_size
        measured[name] = {"view": view, "golden": golden, "coco": coco, "coco_bytes": size}
    layout = (
        f"{shards:,} shards x {rows:,} objects ({shards * rows / 1e6:.1f} M objects on {shards * images / 1e6:.1f} M "
        f"images of the demo's, 640x480; ~126-character reasons), compacted; against {shards // 100} shards "
        f"({shards // 100 * rows:,} objects); run made in {made:.0f} s"
    )
    for key, command, sample in (
        ("view", "oval report view", "--images 24"),
        ("golden", "oval golden export", "--images 100"),
    ):
        (wall, peak), (small_wall, small_peak) = measured["big"][key], measured["small"][key]
        results.record(
            f"memory: `{command}`, peak RSS on the paper's 10.7 M objects / on 100x fewer",
            peak / small_peak,
            "<= 1.25",
            peak / small_peak <= 1.25,
            f"{peak:.0f} MiB against {small_peak:.0f} MiB; {wall:.1f} s against {small_wall:.1f} s (`{command} RUN "
            f"{sample}` as a user runs it, Python's start and imports included); {layout}",
        )
        results.record(
            f"`{command} RUN {sample}` on the paper's 10.7 M objects (seconds, the command as a user runs it)",
            wall,
            "cost, no target",
            True,
            f"{wall:.1f} s, peak {peak:.0f} MiB; {layout}",
        )
    (wall, peak), (small_wall, small_peak) = measured["big"]["coco"], measured["small"]["coco"]
    results.record(
        "`oval export coco RUN --out FILE` (the accepted objects) on the paper's 10.7 M objects (seconds, the "
        "command as a user runs it)",
        wall,
        "cost, no target",
        True,
        f"{wall:.1f} s, peak {peak:.0f} MiB, {measured['big']['coco_bytes'] / 2**30:.2f} GiB of JSON, streamed; "
        f"against {small_wall:.1f} s and {small_peak:.0f} MiB for 100x fewer: the objects are read in export "
        f"order, which DuckDB sorts, holding them; {layout}",
    )
    # Label Studio tasks are for review: its export is measured on the smaller run and one 10 times larger
    # (1.07 M objects make a tasks.json of about 2 GB; the paper's 10.7 M would make 20 GB).
    mid, _ = _run_of("review-run-mid", shards // 10, rows, images)
    tasks = {}
    for name, run_dir in (("small", small), ("mid", mid)):
        shutil.rmtree(out, ignore_errors=True)
        tasks[name] = (
            *_command("export", "labelstudio", str(run_dir), "--out", str(out)),
            (out / "tasks.json").stat().st_size,
        )
    (wall, peak, size), (small_wall, small_peak, small_size) = tasks["mid"], tasks["small"]
    results.record(
        f"`oval export labelstudio RUN --out DIR` on {shards // 10 * rows / 1e6:.2f} M objects (seconds, the "
        "command as a user runs it)",
        wall,
        "cost, no target",
        True,
        f"{wall:.1f} s, peak {peak:.0f} MiB, {size / 2**30:.2f} GiB of tasks, streamed image by image; against "
        f"{small_wall:.1f} s, {small_peak:.0f} MiB and {small_size / 2**20:.0f} MiB for 10x fewer "
        f"({shards // 100 * rows:,} objects): what grows is DuckDB sorting the objects into image order; "
        f"{shards // 10:,} and {shards // 100:,} shards x {rows:,} objects on {images:,} images a shard, compacted",
    )
    shutil.rmtree(out, ignore_errors=True)
    return results
