"""`make bench` part `dam-memory`: the real DAM adapter's memory at 10x more requests, at ScanNet's size."""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from typing import Any

from bench.common import object_masks, peak_rss_mib, photo_frame
from bench.results import PartResults


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def _describe_peak(url: str, images: int, per_image: int) -> dict[str, Any]:
    """In a fresh process: `DamCaptioner.describe_many` over `images` 1296x968 frames of `per_image`
    objects each; the frames and masks are the same arrays every time, so what grows with the count is only
    what the adapter holds (encoded requests, answers). Returns the RSS before and the peak RSS after."""
    from oval.adapters.real.language import DamCaptioner
    from oval.config import CaptionerEndpointConfig, RetryConfig
    from oval.masks import BoxMask

    frame = photo_frame(1296, 968)
    masks = [BoxMask.of(m) for m in object_masks(1296, 968, per_image)]  # as describe passes them
    dam = DamCaptioner(
        CaptionerEndpointConfig(base_url=url, model="m", max_concurrency=32, encode_threads=2), RetryConfig()
    )
    dam.describe_many([(frame, masks[:2])])  # warm up: connections, threads, lazy imports
    before = _rss_mib()
    started = time.perf_counter()
    answers = [a for group in dam.describe_many([(frame, masks)] * images) for a in group]
    seconds = time.perf_counter() - started
    dam.client.close()
    peak = peak_rss_mib()
    return {"before": before, "peak": peak, "answered": sum(isinstance(a, str) for a in answers), "s": seconds}


def _shard_masks(frames: int, per_image: int) -> dict[str, float]:
    """One describe shard's masks (`frames` 1296x968 frames, `per_image` objects each, a seed per frame), as
    the describe stage reads them back from their RLE: as boxes, and as whole-frame arrays (the stage before)."""
    from oval.masks import decode_box_mask, decode_rle, encode_rle

    rles = [encode_rle(m) for k in range(frames) for m in object_masks(1296, 968, per_image, seed=k)]
    cpu = time.process_time()
    boxed = [decode_box_mask(r, 968, 1296) for r in rles]
    box_ms = 1000 * (time.process_time() - cpu) / len(rles)
    box_bytes = sum(b.crop.nbytes for b in boxed)
    del boxed
    cpu = time.process_time()
    full = [decode_rle(r, 968, 1296) for r in rles]
    full_ms = 1000 * (time.process_time() - cpu) / len(rles)
    full_bytes = sum(m.nbytes for m in full)
    return {"box_bytes": box_bytes, "full_bytes": full_bytes, "box_ms": box_ms, "full_ms": full_ms, "n": len(rles)}


def run(images: int = 12, per_image: int = 8, factor: int = 10) -> PartResults:
    """Peak memory of one describe worker's DAM adapter (`DamCaptioner`, max_concurrency 32, 2 encode
    threads) sending `images * per_image` requests of 1296x968 frames (objects of 0.1-40% of the frame,
    DAM's 384-px views), and `factor` times as many, to the vLLM-like loopback server of part saturation
    (in its own process). Each size runs in a fresh process; its peak RSS is the kernel's high-water mark
    of that process's memory (VmHWM).
    The smaller size already exceeds the adapter's bound (2 x max_concurrency = 64 encoded requests held),
    so the comparison is of steady states, not of a partly filled window against a full one."""
    results = PartResults("dam-memory")
    from tests.adapters.loopback import serve_in_process

    ctx = mp.get_context("spawn")
    commands, replies = ctx.Queue(), ctx.Queue()
    model = {"batch_limit": 32, "step_s": 0.015, "step_per_seq_s": 0.0005, "tokens": 60}
    server = ctx.Process(target=serve_in_process, args=(commands, replies), kwargs=model, daemon=True)
    server.start()
    url = f"http://127.0.0.1:{replies.get(timeout=120)}"
    measured = {}
    with ctx.Pool(1, maxtasksperchild=1) as pool:
        for n in (images, images * factor):
            measured[n] = pool.apply(_describe_peak, (url, n, per_image))
    commands.put("stop")
    server.join(timeout=10)
    small, big = measured[images], measured[images * factor]
    ratio = big["peak"] / small["peak"]
    results.record(
        f"memory: the real DAM adapter on {factor}x more requests / fewer (peak RSS of a describe worker, 1296x968)",
        ratio,
        "<= 1.25",
        ratio <= 1.25,
        f"{small['peak']:.0f} MiB peak for {small['answered']} requests ({small['before']:.0f} MiB before them, "
        f"{small['s']:.1f} s), {big['peak']:.0f} MiB for {big['answered']} ({big['before']:.0f} MiB before, "
        f"{big['s']:.1f} s): at most 2 x max_concurrency encoded requests are held, so the peak stays flat; the "
        "frames and masks are the same arrays at both sizes",
    )
    shard = _shard_masks(frames=32, per_image=32)
    results.record(
        "memory: one describe shard's masks, 32 dense 1296x968 frames, read as boxes / as whole frames",
        shard["box_bytes"] / shard["full_bytes"],
        "cost, no target",
        True,
        f"{shard['box_bytes'] / 2**20:.0f} MiB against {shard['full_bytes'] / 2**20:.0f} MiB for {shard['n']} masks "
        "(32 a frame, areas 0.1-40% of the frame, log-uniform), which describe holds until the shard's last "
        f"request is encoded; decoding from the RLE {shard['box_ms']:.3f} against {shard['full_ms']:.3f} CPU-ms a "
        "mask (the box's columns only, against pycocotools' whole frame)",
    )
    return results
