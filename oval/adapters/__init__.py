"""Model adapters: Protocols in `base`, deterministic CPU fakes in `fake`."""

from __future__ import annotations

from oval.adapters.base import Adapter
from oval.config import RunConfig


def build_adapters(kinds: tuple[str, ...], run: RunConfig) -> dict[str, Adapter]:
    """Instantiate the adapters a stage needs (called once per worker, in the stage's setup)."""
    from oval.adapters.fake import build_fake

    return {kind: build_fake(kind, run) for kind in kinds}
