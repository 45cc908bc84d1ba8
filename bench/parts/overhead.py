"""`make bench` part `overhead`: OVAL against the serial loop of the same work, OVAL's own CPU, and a rerun."""

from __future__ import annotations

import glob
import multiprocessing as mp
import os
import time
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from bench.common import (
    ROOT,
    TMP,
    first_commit_s,
    project,
    stop_ray,
    timed_label,
    zero_cost_config,
)
from bench.results import PartResults


def _loop_chunk(paths: list[str]) -> tuple[list[dict[str, Any]], float, float]:
    """The unavoidable work, serially: decode, masks, anchors, the encodings real adapters send; also the CPU
    seconds of those request encodings alone (the DAM PNGs and the judge's JPEGs) and of the decoding."""
    import cv2

    from oval.adapters.base import JudgeRequest
    from oval.adapters.fake.instant import InstantCaptioner, InstantDetector, InstantJudge
    from oval.imaging import read_image
    from oval.masks import encode_rle
    from oval.stages.anchor import interior_point

    cv2.setNumThreads(1)  # one process per core, as a stage worker's OpenCV runs on its one reserved CPU
    rows = []
    encoding = decoding = 0.0
    detector, captioner, judge = InstantDetector(), InstantCaptioner(), InstantJudge()
    for rel in paths:
        cpu = time.process_time()
        image = read_image(str(ROOT), rel)
        decoding += time.process_time() - cpu
        (dets,) = detector.detect([image])
        masks = [d.mask for d in dets]
        cpu = time.process_time()
        captioner.describe(image, masks)
        encoding += time.process_time() - cpu
        requests = []
        for k, m in enumerate(masks):
            x, y = interior_point(m)
            requests.append(
                JudgeRequest(object_id=f"{rel}{k}", anchor_px=(x, y), anchor=(x, y), label="box", description="d")
            )
            rows.append({"image": rel, "k": k, "x": x, "y": y, "rle": encode_rle(m)})
        cpu = time.process_time()
        judge.judge(image, requests)
        encoding += time.process_time() - cpu
    return rows, encoding, decoding


def run() -> PartResults:
    results = PartResults("overhead")
    from oval.datasets.demo import ensure_demo_dataset

    ensure_demo_dataset(str(ROOT))
    paths = sorted(os.path.relpath(p, ROOT) for p in glob.glob(str(ROOT / "images/*/*.png")))
    started = time.perf_counter()
    with mp.get_context("spawn").Pool(2) as pool:  # one process per core
        parts = pool.map(_loop_chunk, [paths[0::2], paths[1::2]])
    loop_rows = [r for p, _, _ in parts for r in p]
    pq.write_table(pa.Table.from_pylist(loop_rows), TMP / "loop.parquet")
    loop = time.perf_counter() - started
    encoding_ms = 1000 * sum(e for _, e, _ in parts) / len(loop_rows)  # per object: a PNG each, a JPEG per image
    decode_ms = 1000 * sum(d for _, _, d in parts) / len(paths)  # per image
    redecode_ms = 2 * decode_ms * len(paths) / len(loop_rows)  # describe and judge decode each image again
    run_dir = TMP / "overhead"
    run = zero_cost_config({"dataset": "demo", "root": str(ROOT)}, run_dir)
    stop_ray()
    since = time.time()
    oval = timed_label(run)
    first = first_commit_s(run_dir, since)
    rows = project(run_dir, "640x480", "sparse")
    results.projection += rows
    ms = {p["stage"]: p["cpu_ms_per_unit"] for p in rows}
    per_image = ms["propose"]
    per_object = sum(v for stage, v in ms.items() if stage != "propose")
    per_frame = len(loop_rows) / len(paths)
    budget, floor = 2 * per_frame + 5, decode_ms + encoding_ms * per_frame  # ms per image
    results.record(
        "OVAL's own CPU per object and image (instant model fakes; per object: anchor .. annotate; per image: "
        "propose)",
        round(per_object, 2),
        "<= 2 ms per object and <= 5 ms per image",
        per_object <= 2 and per_image <= 5,
        f"{per_object:.2f} ms per object and {per_image:.2f} ms per image ({len(paths)} demo images of 640x480, "
        f"{len(loop_rows) / len(paths):.0f} objects each; the stage workers' CPU from their markers, the same run as "
        f"the projection below). Of the per-object figure, {encoding_ms:.2f} ms is building the model requests "
        f"(DAM's RGBA PNG at its 384-px views per object, the judge's JPEG per image: measured in the serial "
        f"loop), {redecode_ms:.2f} ms decoding each image again in describe and judge ({decode_ms:.1f} ms a "
        f"decode; propose's counts per image); the rest, {per_object - encoding_ms - redecode_ms:.2f} ms, is "
        "OVAL's bookkeeping (Ray batches, Parquet, commits, progress, masks from RLE). Per image, the targets "
        f"allow {budget:.0f} ms (2 x {per_frame:.0f} objects + 5); decoding it once and building its requests, "
        f"with nothing else, took {floor:.1f} ms in the serial loop",
    )
    ratio = oval / loop
    results.record(
        "pipeline overhead (OVAL time / serial loop time, 300 images, 2 cores)",
        ratio,
        "<= 1.5",
        ratio <= 1.5,
        f"OVAL {oval:.1f} s incl. Ray start (its first shard committed after {first:.1f} s: Ray's and seven actors' "
        f"start, one shard), loop {loop:.1f} s ({len(paths)} images, 7 objects each)",
    )
    fused_dir = TMP / "overhead-fused"
    fused_run = zero_cost_config(
        {"dataset": "demo", "root": str(ROOT)}, fused_dir, ("anchor", "judge", "pools", "annotate")
    )
    stop_ray()  # a fresh Ray, as for the run above
    since = time.time()
    fused = timed_label(fused_run)
    fused_first = first_commit_s(fused_dir, since)
    fused_ms = {p["stage"]: p["cpu_ms_per_unit"] for p in project(fused_dir, "640x480", "sparse")}
    results.record(
        "pipeline overhead with fused stages (OVAL time / serial loop time, resources.fuse: anchor, judge, pools, "
        "annotate)",
        fused / loop,
        "cost, no target",
        True,
        f"OVAL {fused:.1f} s incl. Ray start (first shard after {fused_first:.1f} s), loop {loop:.1f} s (the same "
        "300 images): two worker pools "
        f"(propose with anchor; describe with judge, pools and annotate) against six; the judge's CPU "
        f"{fused_ms['judge']:.2f} ms per object fused (it decodes no image) against {ms['judge']:.2f} unfused",
    )
    rerun = timed_label(run)
    results.record(
        "resume: rerun of a finished run / original",
        rerun / oval,
        "<= 0.05",
        rerun / oval <= 0.05,
        f"rerun {rerun:.2f} s (plan with sha256 verification of every file)",
    )
    return results
