"""Shards: how frames are split into units of work (their commit lives in `oval.rundir`)."""

from oval.sharding.assign import assign_shards
from oval.sharding.split import split_frames

__all__ = ["assign_shards", "split_frames"]
