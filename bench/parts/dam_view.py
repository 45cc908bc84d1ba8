"""`make bench` part `dam_view`: DAM requests at its 384-px views against full resolution."""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

from bench.common import (
    object_masks,
    photo_frame,
)
from bench.results import PartResults


def run(objects: int = 64) -> PartResults:
    """DAM's request per object at ScanNet's 1296x968 (view downscale, RGBA, PNG, base64: the adapter's
    whole request-image path), downscaled to DAM's 384-px views against full resolution, on the same
    photo-like frame and masks: disks whose area fractions are log-uniform from 0.1% to 40% of the frame
    (small objects keep full resolution, large ones shrink)."""
    results = PartResults("dam-view")
    from oval.adapters.real.chat import png_data_url
    from oval.adapters.real.dam_view import RequestImages, dam_view, view_dims
    from oval.config import CaptionerEndpointConfig
    from oval.masks import BoxMask

    steps = CaptionerEndpointConfig.model_fields["view_steps"].default  # what the adapter sends by default
    frame, masks = photo_frame(1296, 968), object_masks(1296, 968, objects)

    def request(mask: np.ndarray, view_size: int | None) -> int:
        image, m = dam_view(frame, mask, view_size, steps)
        return len(png_data_url(np.dstack([image, np.where(m, 255, 0).astype(np.uint8)])))

    costs = {}
    for view_size in (None, 384):
        request(masks[0], view_size)
        started = time.process_time()
        size = sum(request(m, view_size) for m in masks)
        costs[view_size] = ((time.process_time() - started) / objects * 1000, size / objects / 2**20)
    ratio = costs[384][0] / costs[None][0]
    results.record(
        "describe request at 1296x968: CPU with DAM's 384-px views / full resolution",
        ratio,
        "cost, no target",
        True,
        f"{costs[384][0]:.1f} ms and {costs[384][1]:.2f} MiB per object downscaled (view_steps {steps}), "
        f"{costs[None][0]:.1f} ms and {costs[None][1]:.2f} MiB at full resolution ({objects} objects, area "
        "0.1-40% of the frame, log-uniform; CPU time of the whole request-image path)",
    )

    def per_frame_cost(groups: list[list[np.ndarray]], steps: int | None) -> tuple[float, int, int]:
        """CPU seconds and base64 bytes of the adapter's path (RequestImages) over `groups`, and how many
        request sizes the frames used."""
        cpu, size, sizes = 0.0, 0, 0
        for group in groups:
            boxed = [BoxMask.of(m) for m in group]  # as describe holds them, decoded from the RLE (part dam-memory)
            started = time.process_time()
            images = RequestImages(frame, boxed, 384, steps)
            size += sum(len(images.url(k)) for k in range(len(group)))
            cpu += time.process_time() - started
            sizes += len(Counter(view_dims(m, 384, steps) for m in boxed))
        return cpu, size, sizes

    # The adapter encodes a frame's masks together (RequestImages): masks sent at one size share the frame's
    # deflated rows. Frames of 8 objects (the sparse pool's ~8.4 per image) and 32 (dense, ~32).
    for per_frame in (8, 32):
        groups = [masks[i : i + per_frame] for i in range(0, objects - per_frame + 1, per_frame)]
        n = sum(len(group) for group in groups)
        started = time.process_time()
        for group in groups:
            for m in group:
                request(m, 384)
        alone = time.process_time() - started
        per_frame_cost(groups[:1], steps)  # warm
        together, size, sizes = per_frame_cost(groups, steps)
        exact, exact_size, exact_sizes = per_frame_cost(groups, None)
        results.record(
            f"describe requests at 1296x968, {per_frame} objects per frame: CPU encoded per frame / one at a time",
            together / alone,
            "cost, no target",
            True,
            f"{together / n * 1000:.1f} ms per object encoded per frame (the adapter's path, from masks "
            "as describe holds them, their boxes), "
            f"{alone / n * 1000:.1f} ms one at a time; {len(groups)} frames, {n} objects in "
            f"{sizes} request sizes (a size used twice or more in a frame is encoded once for it; view_steps "
            f"{steps}); the same masks as the row above",
        )
        results.record(
            f"describe requests at 1296x968, {per_frame} objects per frame: CPU with view_steps {steps} / with each "
            "object's own downscale",
            together / exact,
            "cost, no target",
            True,
            f"{together / n * 1000:.1f} against {exact / n * 1000:.1f} ms per object, {size / n / 2**20:.2f} "
            f"against {exact_size / n / 2**20:.2f} MiB of base64 per object ({size / exact_size - 1:+.1%}), "
            f"{sizes} against {exact_sizes} request sizes in {len(groups)} frames; both encoded per frame, "
            "the same masks as the rows above",
        )
    return results
