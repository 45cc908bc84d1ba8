"""Shards: how frames are split into units of work, and how each unit is committed."""

from oval.sharding.commit import (
    MARKER_VERSION,
    RunStore,
    ShardCorrupt,
    check_files,
    commit_shard,
    data_file,
    data_sha,
    failure_path,
    is_committed,
    marker_path,
    read_committed,
    read_failure,
    read_marker,
    record_failure,
    remove_temp_files,
    shard_name,
)
from oval.sharding.split import split_frames

__all__ = [
    "MARKER_VERSION",
    "RunStore",
    "ShardCorrupt",
    "check_files",
    "commit_shard",
    "data_file",
    "data_sha",
    "failure_path",
    "is_committed",
    "marker_path",
    "read_committed",
    "read_failure",
    "read_marker",
    "record_failure",
    "remove_temp_files",
    "shard_name",
    "split_frames",
]
