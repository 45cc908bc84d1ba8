"""Deterministic split of a frame list into shards."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeVar

T = TypeVar("T")


def split_frames(frames: Sequence[T], shard_size: int) -> list[list[T]]:
    """Contiguous chunks of `shard_size` frames, in the reader's (sorted, deterministic) order."""
    if shard_size < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    return [list(frames[i : i + shard_size]) for i in range(0, len(frames), shard_size)]
