"""Shards: how frames are split into units of work (their commit lives in `oval.rundir`)."""

from oval.sharding.split import split_frames

__all__ = ["split_frames"]
