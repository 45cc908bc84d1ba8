"""Shards: how frames are split into units of work, and how each unit is committed."""

from oval.sharding.commit import (
    RunStore,
    ShardCorrupt,
    commit_shard,
    is_committed,
    marker_path,
    read_committed,
    read_marker,
    shard_name,
)
from oval.sharding.split import split_frames

__all__ = [
    "RunStore",
    "ShardCorrupt",
    "commit_shard",
    "is_committed",
    "marker_path",
    "read_committed",
    "read_marker",
    "shard_name",
    "split_frames",
]
