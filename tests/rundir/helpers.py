"""Rewriting a committed shard the way a worker would: new rows under the same fingerprint and inputs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa

from oval.rundir import RunStore, commit_shard, data_file, read_committed, read_marker


def recommit(run_dir: Path | str, table: str, shard_id: int, edit: Any) -> None:
    """Commit `edit(rows)` as the shard's new data, keeping every other file, the fingerprint and inputs."""
    store = RunStore.open(str(run_dir), create=False)
    marker = read_marker(store, table, shard_id)
    rel = data_file(table, shard_id)
    old = read_committed(store, rel, marker)
    files: dict[str, pa.Table | bytes] = {r: read_committed(store, r, marker) for r in marker.files if r != rel}
    files[rel] = pa.Table.from_pylist(edit(old.to_pylist()), schema=old.schema)
    commit_shard(store, table, shard_id, marker.fingerprint, files, marker.stats, marker.inputs, marker.lineage)
