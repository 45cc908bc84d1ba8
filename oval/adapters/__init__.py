"""Model adapters: Protocols in `base`, deterministic CPU fakes in `fake`, the real models in `real`, retries
in `retry`, and the registry that builds each from its own config slices (`registry`)."""

from __future__ import annotations

from oval.adapters.registry import build_adapter, build_adapters

__all__ = ["build_adapter", "build_adapters"]
