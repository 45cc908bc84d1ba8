"""`make bench` part `reports`: report commands on the paper's 10.7 M objects."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from bench.common import TMP, commit_made_shard, made_fingerprints, write_run_record
from bench.results import PartResults


def _paper_scale_run(run_dir: Path, shards: int, rows: int, frames: int) -> float:
    """A committed run directory in the paper-scale layout (one annotations and one frames file per shard,
    markers, run.json) whose text is shaped like a demo run's: labels from a 5,000-phrase vocabulary,
    ~80-character descriptions and ~126-character reasons that stay distinct after `reason_key` (every
    rejection says something of its own, as a reasoning judge's do), 70% accepted, 8 datasets, both
    proposers. Returns the seconds it took."""
    import pyarrow.compute as pc

    from oval.rundir import RunStore
    from oval.schemas import ErrorRow, to_table
    from oval.text import reason_key

    shutil.rmtree(run_dir, ignore_errors=True)
    store = RunStore.open(str(run_dir))
    rng = np.random.default_rng(0)
    onsets, rimes = ("gr", "bl", "st", "tr", "pl", "cr", "sh", "fl"), ("ey", "ack", "one", "ain", "ank", "ush", "elf")
    words = np.array([f"{a}{b}{c}" for a in onsets for b in rimes for c in ("", "er", "ing", "y", "ish", "ly")])
    vocab = np.array([f"{a} {b}" for a in words[:100] for b in words[100:150]])  # 5,000 labels of 336 words
    datasets = ["scannet", "hm3d", "coco", "nuscenes", "nuimages", "navila", "sunrgbd", "matterport3d"]
    no_errors = to_table(ErrorRow, [])
    started = time.perf_counter()

    def sentence(*parts: Any) -> pa.Array:
        arrays = [
            p if isinstance(p, pa.Array) else pa.array(p) if isinstance(p, list) else pa.scalar(p) for p in parts
        ]
        return pc.binary_join_element_wise(*arrays, "")

    def pick(n: int) -> pa.Array:
        return pa.array(words[rng.integers(0, len(words), n)])

    for s in range(shards):
        dataset, proposer = datasets[s % 8], "dense" if s % 3 == 0 else "sparse"
        images = [f"{s:05d}{i:03d}{'0' * 8}" for i in range(frames)]
        picks = rng.integers(0, frames, rows)
        verdict = np.where(rng.random(rows) < 0.7, "accept", "reject")
        label = vocab[rng.integers(0, len(vocab), rows)]
        description = sentence("A ", pick(rows), " ", pa.array(label), " with a ", pick(rows),
                               " surface, next to the ", pick(rows), " ", pick(rows), ".")  # fmt: skip
        reason = sentence(np.where(verdict == "accept", "The point lies on the ", "The point falls on the ").tolist(),
                          pick(rows), " part of the ", pick(rows), ", which is ", pick(rows), ", not the ",
                          pa.array(label), " the label names; it is ", pick(rows), ".")  # fmt: skip
        ann = pa.table(
            {
                "object_id": [f"{s:05d}{k:04d}{'0' * 7}" for k in range(rows)],
                "image_id": [images[i] for i in picks],
                "image_path": [f"scene{s:05d}/color/{i:06d}.jpg" for i in picks],
                "dataset": [dataset] * rows,
                "proposer": [proposer] * rows,
                "label": label.tolist(),
                "description": description,
                "verdict": verdict.tolist(),
                "reason": reason,
                # as annotate writes it: the key of a rejection's reason, null for the other verdicts
                "reason_key": [
                    reason_key(r) if v == "reject" else None
                    for r, v in zip(reason.to_pylist(), verdict.tolist(), strict=True)
                ],
            }
        )
        fr = pa.table({"image_id": images, "dataset": [dataset] * frames, "image_path": [f"{i}.jpg" for i in images]})
        commit_made_shard(store, s, fr, ann, no_errors)
    write_run_record(
        store,
        {"dataset": "mixed", "proposer": "sparse"},
        made_fingerprints(),
        shards,
    )
    return time.perf_counter() - started


def run(shards: int = 40_625, rows: int = 263, frames: int = 32) -> PartResults:
    """`report stats` and `report golden` as the CLI runs them (completeness check and verified reads) on
    the paper's sparse pool: 40,625 shards x 263 objects = 10.7 M objects in 81,250 frames and annotations
    files, with realistic text, in a run of all seven tables (`_paper_scale_run`: 20 files a shard), and a
    golden set of 4,000 of its objects. Cold: the first report after the run (every file hashed); warm: the
    next ones (the verification cache in the run directory)."""
    results = PartResults("reports")
    from oval.cli.reports import checked
    from oval.reports import runs
    from oval.reports.agreement import golden_report
    from oval.reports.stats import stats_report
    from oval.rundir import RunDir
    from oval.rundir.compact import compact
    from oval.rundir.layout import COMPACTED_FILE, VERIFIED_FILE

    run_dir = TMP / "paper-run"
    # Making the run takes ~20 minutes here: a later `make bench` reuses it when it was made the same way.
    from oval.rundir.commit import ZSTD_FROM_BYTES

    # The writer's codec rule is part of how a run was made: shards written otherwise read at another speed.
    made_as = json.dumps(
        {"generator": 3, "shards": shards, "rows": rows, "frames": frames, "zstd_from_bytes": ZSTD_FROM_BYTES}
    )
    stamp = run_dir / "bench-made-as.json"
    if stamp.exists() and stamp.read_text() == made_as:
        made = json.loads((run_dir / "bench-made-in.json").read_text())
    else:
        made = _paper_scale_run(run_dir, shards, rows, frames)
        (run_dir / "bench-made-in.json").write_text(json.dumps(made))
        stamp.write_text(made_as)
    golden = TMP / "paper-golden"
    shutil.rmtree(golden, ignore_errors=True)
    golden.mkdir()
    duckdb.execute(f"""COPY (SELECT object_id, image_id, 'images/' || image_id || '.png' AS image_path, 1296 AS width,
        968 AS height, 1 AS marker, 500 AS anchor_x, 500 AS anchor_y, label, description, proposer, dataset,
        NULL AS anchor_method, (hash(object_id) % 10)::BIGINT < 7 AS human_correct
        FROM read_parquet('{run_dir}/annotations/*.parquet') USING SAMPLE 4000 ROWS (reservoir, 7))
        TO '{golden}/golden.parquet' (FORMAT parquet)""")
    size = sum(p.stat().st_size for t in ("frames", "annotations") for p in (run_dir / t).glob("*.parquet")) / 2**30
    files = sum(len(names) for _, _, names in os.walk(run_dir))

    def timed(report: Callable[[], Any]) -> tuple[float, float]:
        runs._CACHES.clear()  # a new process: only the cache file in the run directory is kept
        started, cpu = time.perf_counter(), time.process_time()
        with runs.one_snapshot():  # as the CLI runs a report: the completeness check, then the report, both
            lines, _ = checked(lambda: (runs.incomplete([str(run_dir)]), report()))  # beside the state check
            assert not lines
        return time.perf_counter() - started, time.process_time() - cpu

    def both() -> dict[str, tuple[float, float]]:
        timed(lambda: stats_report([str(run_dir)]))  # warms the verification cache (cold is measured below)
        return {
            "report stats": timed(lambda: stats_report([str(run_dir)])),
            "report golden (4,000 golden objects)": timed(lambda: golden_report([str(run_dir)], str(golden))),
        }

    # Before: the reports over the 81,250 shard files, as a run without its final compaction is read.
    (run_dir / COMPACTED_FILE).unlink(missing_ok=True)
    (run_dir / VERIFIED_FILE).unlink(missing_ok=True)
    stats_cold = timed(lambda: stats_report([str(run_dir)]))
    shard_files = both()
    # The run's final step, as `oval label` ends a complete run (`pipeline.run._compact`).
    started, cpu = time.perf_counter(), time.process_time()
    rd = RunDir.open(str(run_dir))
    chosen = {t: [rd.current(t, s) for s in rd.shard_ids] for t in rd.tables}
    compaction = compact(rd.store, rd.tables, chosen)
    compact_wall, compact_cpu = time.perf_counter() - started, time.process_time() - cpu
    compacted = both()
    compacted_mib = sum(f.bytes for f in compaction.files.values()) / 2**20

    def cli(*args: str) -> float:
        """Seconds of `oval report ...` as a user runs it: a new process (imports, completeness check, report,
        rendering and writing it); the median of 3."""
        times = []
        for _ in range(3):
            started = time.perf_counter()
            cmd = [sys.executable, "-m", "oval.cli.main", "report", *args, "--out", str(TMP / "paper-reports")]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times.append(time.perf_counter() - started)
        return sorted(times)[1]

    as_run = {
        "report stats": cli("stats", str(run_dir)),
        "report golden (4,000 golden objects)": cli("golden", str(run_dir), "--golden", str(golden)),
    }
    detail = (
        f"{shards:,} shards x {rows} objects ({shards * rows / 1e6:.1f} M objects; frames and annotations in "
        f"{2 * shards:,} shard files, {size:.1f} GiB of Parquet, in a run of seven tables: {files:,} files in all; "
        f"~126-character reasons, distinct per rejection), run made in {made:.0f} s"
    )
    for name, (wall, cpu) in compacted.items():
        before_wall, before_cpu = shard_files[name]
        command = as_run[name]
        results.record(
            f"`oval {name}` on the paper's 10.7 M sparse objects, realistic text and file layout (seconds, the "
            "command as a user runs it)",
            command,
            "< 5",
            command < 5,
            f"{command:.1f} s for the command (median of 3 runs, Python's start and imports included); in the "
            f"process {wall:.1f} s wall, {cpu:.1f} CPU-s from the run's compacted tables ({len(compaction.files)} "
            f"files, {compacted_mib:.0f} MiB); over the shard files (before compaction): {before_wall:.1f} s wall, "
            f"{before_cpu:.1f} CPU-s; verification cache warm; {detail}",
        )
    results.record(
        "compaction, the final step of a complete run: frames and annotations of 10.7 M objects (seconds)",
        compact_wall,
        "cost, no target",
        True,
        f"{compact_wall:.1f} s wall, {compact_cpu:.1f} CPU-s: {2 * shards:,} shard files read and verified by "
        f"sha256, {len(compaction.files)} files written ({compacted_mib:.0f} MiB); the first report over the "
        f"shard files after the run (every file hashed): stats {stats_cold[0]:.1f} s; {detail}",
    )
    return results
