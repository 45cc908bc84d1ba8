"""The benchmark's parts, one module each; each `run()` measures and returns its `PartResults`."""

from __future__ import annotations

from collections.abc import Callable

from bench.parts import (
    dam_memory,
    dam_view,
    encode,
    memory,
    mix,
    overhead,
    plan,
    progress,
    projection,
    reports,
    review,
    s3,
    saturation,
    verified,
)
from bench.results import PartResults

# The order `make bench` runs them in, and the order of their rows in results.json.
PARTS: dict[str, Callable[[], PartResults]] = {
    "memory": memory.run,
    "saturation": saturation.run,
    "mix": mix.run,
    "overhead": overhead.run,
    "projection": projection.run,
    "reports": reports.run,
    "review": review.run,
    "verified": verified.run,
    "s3": s3.run,
    "plan": plan.run,
    "encode": encode.run,
    "dam-view": dam_view.run,
    "dam-memory": dam_memory.run,
    "progress": progress.run,
}

__all__ = ["PARTS"]
