"""`make bench` part `mix`: mixtures built, and `oval mix` end to end."""

from __future__ import annotations

import glob
import json
import multiprocessing as mp
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from bench.common import (
    ROOT,
    TMP,
    machine_busy_s,
    write_run_record,
)
from bench.results import PartResults


def _mix_chunk(args: tuple[list[str], int]) -> tuple[int, float]:
    """Build the examples of annotations shards (read once, before the clock) `repeats` times over; returns
    the examples and the process's CPU-seconds for the building alone."""
    from oval.config import MixConfig
    from oval.mixtures.build import OBJECT_COLUMNS, build_examples
    from oval.mixtures.shard import _images

    paths, repeats = args
    cfg = MixConfig()
    tables = [pq.read_table(p, columns=list(OBJECT_COLUMNS)) for p in paths]
    images = [_images(t, {"run": "r", "root": "/data"}, cfg, {}) for t in tables]
    build_examples(tables[0], images[0], cfg)  # first-call costs (lazy imports) stay out of the figure
    n, started = 0, time.process_time()
    for _ in range(repeats):
        for table, refs in zip(tables, images, strict=True):
            n += build_examples(table, refs, cfg).num_rows
    return n, time.process_time() - started


def _write_source_shards(args: tuple[str, str, list[int], int]) -> int:
    """Commit annotations shards `shard_ids` of `run_dir`, each `images_per_shard` images of the demo run at
    `demo` under new image and object ids; returns their rows."""
    import pyarrow.compute as pc

    from oval.rundir import RunStore, commit_shard, data_file

    run_dir, demo_dir, shard_ids, images_per_shard = args
    demo = pq.read_table(sorted(glob.glob(f"{demo_dir}/annotations/*.parquet")))
    ids = sorted(set(demo.column("image_id").to_pylist()))
    by_image = {i: demo.filter(pc.equal(demo.column("image_id"), i)) for i in ids}
    store = RunStore.open(run_dir)
    rows = 0
    for s in shard_ids:
        parts = []
        for k in range(images_per_shard):
            t = by_image[ids[(s * images_per_shard + k) % len(ids)]]
            image_id = f"{s:05d}{k:03d}{'0' * 8}"
            t = t.set_column(t.schema.get_field_index("image_id"), "image_id", pa.array([image_id] * t.num_rows))
            oids = [f"{image_id}{j:04d}" for j in range(t.num_rows)]
            parts.append(t.set_column(t.schema.get_field_index("object_id"), "object_id", pa.array(oids)))
        table = pa.concat_tables(parts)
        rows += table.num_rows
        commit_shard(store, "annotations", s, "fp-ann", {data_file("annotations", s): table}, {"rows": table.num_rows})
    return rows


def _mix_source_run(
    run_dir: Path, shards: int, proposer: str, compacted: bool, images_per_shard: int = 32
) -> tuple[int, float]:
    """A run directory of `shards` committed annotations shards in the paper's layout (32 images each), made
    of the `proposer` demo run's rows under new image and object ids (two processes write them), and with
    `compacted` its annotations compacted, as `oval label` ends a complete run. A later `make bench` reuses
    a run made the same way. Returns its rows and the seconds it took to make."""
    from oval.rundir import RunDir, RunStore
    from oval.rundir.commit import ZSTD_FROM_BYTES
    from oval.rundir.compact import REPORT_TABLES, compact

    demo = f"runs/demo-{proposer}"
    made_as = json.dumps(
        {
            "generator": 2,
            "shards": shards,
            "images_per_shard": images_per_shard,
            "compacted": compacted,
            "zstd_from_bytes": ZSTD_FROM_BYTES,
            "demo": json.loads((Path(demo) / "run.json").read_text())["fingerprints"]["annotations"],
        }
    )
    stamp, made_in = run_dir / "bench-made-as.json", run_dir / "bench-made-in.json"
    if stamp.exists() and stamp.read_text() == made_as:
        return tuple(json.loads(made_in.read_text()))  # type: ignore[return-value]
    started = time.perf_counter()
    shutil.rmtree(run_dir, ignore_errors=True)
    ids = list(range(shards))
    with mp.get_context("spawn").Pool(2) as pool:
        rows = sum(pool.map(_write_source_shards, [(str(run_dir), demo, ids[k::2], images_per_shard) for k in (0, 1)]))
    write_run_record(
        RunStore.open(str(run_dir)),
        {"dataset": "demo", "proposer": proposer, "root": str(ROOT.resolve())},
        {"annotations": "fp-ann"},
        shards,
    )
    if compacted:
        rd = RunDir.open(str(run_dir))
        compact(
            rd.store, rd.tables, {t: [rd.current(t, s) for s in rd.shard_ids] for t in REPORT_TABLES if t in rd.tables}
        )
    made = (rows, time.perf_counter() - started)
    made_in.write_text(json.dumps(made))
    stamp.write_text(made_as)
    return made


def _mix(run_dir: Path, out: Path) -> tuple[int, float, float, int]:
    """`oval mix RUN --out OUT` as a user runs it (a new process); (examples, wall s, machine CPU-s, shards)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "oval.cli.main", "mix", str(run_dir), "--out", str(out)]
    busy, started = machine_busy_s(), time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall, cpu = time.perf_counter() - started, machine_busy_s() - busy
    manifest = json.loads((out / "manifest.json").read_text())
    return manifest["stats"]["examples"], wall, cpu, manifest["shards"]


def run(shards: int = 40_625, dense_shards: int = 1250) -> PartResults:
    """`oval mix` end to end as a user runs it (a subprocess that starts Ray, reads the annotations, builds,
    writes Parquet and JSONL and commits) on the paper's scale: a sparse run of `shards` annotations shards of
    32 images (1.3 M images), compacted as `oval label` leaves a complete run, against >= 10k examples per
    CPU-second of the whole machine. Also, as costs: the build alone, and a dense run of `dense_shards`
    shards (31 objects per image) read from its shard files; and a one-shard mix (the fixed cost: Python,
    Ray's start)."""
    results = PartResults("mix")
    paper, dense, one = TMP / "mix-paper", TMP / "mix-run", TMP / "mix-run-1"
    paper_rows, paper_made = _mix_source_run(paper, shards, "sparse", compacted=True)
    dense_rows, _ = _mix_source_run(dense, dense_shards, "dense", compacted=False)
    _mix_source_run(one, 1, "sparse", compacted=True)
    paths = sorted(str(p) for p in (dense / "annotations").glob("*.parquet"))[:100]
    with mp.get_context("spawn").Pool(2) as pool:
        done = pool.map(_mix_chunk, [(paths[0::2], 10), (paths[1::2], 10)])
    n, cpu = sum(d[0] for d in done), sum(d[1] for d in done)
    results.record(
        "mixtures: the columnar build alone, examples per CPU-second (32 dense images per shard, 31 objects each)",
        n / cpu,
        "cost, no target",
        True,
        f"{n} examples from {len(paths)} annotations shards built 10 times over on 2 processes in {cpu:.1f} "
        "CPU-s of building (the processes' own CPU around the build: no reading, writing, commit or imports)",
    )

    single = _mix(one, TMP / "mix-out-1")
    examples, wall, cpu, mixture_shards = _mix(paper, TMP / "mix-out")
    shutil.rmtree(TMP / "mix-out", ignore_errors=True)  # 1.5 GiB of examples and conversations
    rate = examples / cpu
    marginal = (examples - single[0]) / (cpu - single[2])
    results.record(
        "mixtures: `oval mix` end to end at the paper's scale, examples per CPU-second (the whole machine's CPU: "
        "driver and Ray)",
        rate,
        ">= 10000",
        rate >= 10000,
        f"{examples:,} examples from a sparse run of {shards:,} annotations shards ({paper_rows:,} rows: 32 "
        f"sparse demo images per shard, {paper_rows / (32 * shards):.1f} objects each; the paper's pool has "
        f"8.4), compacted as `oval label` leaves a complete run (run made in {paper_made:.0f} s), into "
        f"{mixture_shards:,} mixture shards in {wall:.1f} s wall, {cpu:.1f} CPU-s; past the fixed cost of a "
        f"one-shard `oval mix` ({single[2]:.1f} CPU-s, {single[1]:.1f} s: Python imports and Ray's start) "
        f"{marginal:,.0f} examples per CPU-s",
    )
    d_examples, d_wall, d_cpu, d_shards = _mix(dense, TMP / "mix-out-dense")
    results.record(
        "mixtures: `oval mix` end to end on dense images from shard files, examples per CPU-second (the whole "
        "machine's CPU)",
        d_examples / d_cpu,
        "cost, no target",
        True,
        f"{d_examples:,} examples from {dense_shards:,} annotations shards ({dense_rows:,} rows, 32 dense demo "
        f"images each, 31 objects per image), not compacted (one file and one marker read per shard), into "
        f"{d_shards} mixture shards in {d_wall:.1f} s wall, {d_cpu:.1f} CPU-s",
    )
    return results
