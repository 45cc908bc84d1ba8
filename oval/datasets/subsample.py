"""Frame subsampling within each scene: every k-th frame, and/or a new frame only after the camera moved."""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import Any


def subsample(
    frames: Iterable[dict[str, Any]], step: int = 1, min_travel: float | None = None
) -> Iterator[dict[str, Any]]:
    """Keep every `step`-th frame of each scene (in listing order), then drop frames whose camera moved less
    than `min_travel` (pose units, metres for ScanNet) since the last kept one. Frames without a pose are kept.

    A stream: it holds one counter and one position per scene, never the frames, so a listing of millions
    of frames passes through it without being held in memory."""
    seen: dict[Any, int] = {}
    last: dict[Any, tuple[float, float, float]] = {}
    for f in frames:
        scene = f.get("scene")
        k = seen.get(scene, 0)
        seen[scene] = k + 1
        if k % step:
            continue
        pose = f.get("pose")
        if min_travel is not None and pose:
            position = (pose[3], pose[7], pose[11])
            previous = last.get(scene)
            if previous is not None and math.dist(previous, position) < min_travel:
                continue
            last[scene] = position
        yield f


__all__ = ["subsample"]
