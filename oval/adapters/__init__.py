"""Model adapters: Protocols in `base`, deterministic CPU fakes in `fake`, retries in `retry`."""

from __future__ import annotations

from oval.adapters.base import Adapter
from oval.config import RunConfig


def build_adapters(kinds: tuple[str, ...], run: RunConfig) -> dict[str, Adapter]:
    """Instantiate the adapters a stage needs (called once per worker, in the stage's setup)."""
    from oval.adapters.fake import build_fake
    from oval.adapters.fake.faults import FaultyAdapter
    from oval.adapters.real import build_real

    adapters: dict[str, Adapter] = {}
    for kind in kinds:
        adapter = build_real(kind, run) if run.adapters == "real" else build_fake(kind, run)
        if kind in run.fake.fault_kinds:
            adapter = FaultyAdapter(adapter, kind, run.fake, run.retry, run.seed)
        adapters[kind] = adapter
    return adapters
