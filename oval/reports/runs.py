"""Reading a run folder for reports: only committed shards, and the config the run was made with."""

from __future__ import annotations

import glob
import os
from typing import Any

from oval.sharding import RunStore, read_marker


class ReportError(Exception):
    """A report cannot be made from its inputs; the message names the file and the problem."""


def run_meta(run_dir: str) -> dict[str, Any]:
    """run.json of a run folder ({} for a folder made by another tool)."""
    if not os.path.isdir(run_dir):
        raise ReportError(f"{run_dir}: no such run directory")
    return RunStore.open(run_dir).read_json("run.json") or {}


def table_files(run_dir: str, table: str, folder: str | None = None) -> list[str]:
    """The Parquet files of `table` that are committed under the run's current fingerprint.

    A folder without run.json (written by another tool) is read as it is: every `table/*.parquet`.
    `folder` picks another file set committed under the same markers (e.g. 'errors/judge').
    """
    folder = folder or table
    meta = run_meta(run_dir)
    fingerprint = meta.get("fingerprints", {}).get(table)
    if fingerprint is None:
        files = sorted(glob.glob(os.path.join(glob.escape(run_dir), folder, "*.parquet")))
    else:
        store = RunStore.open(run_dir)
        files = []
        for shard_id in range(meta.get("shards", 0)):
            marker = read_marker(store, table, shard_id)
            if marker and marker.get("fingerprint") == fingerprint:
                files += [store.path(rel) for rel in marker["files"] if rel.startswith(f"{folder}/")]
    if not files:
        raise ReportError(f"{os.path.join(run_dir, folder)}: no committed shards (has the run finished?)")
    return files


def anchor_method(run_dir: str) -> str | None:
    return run_meta(run_dir).get("config", {}).get("anchor", {}).get("method")


__all__ = ["ReportError", "anchor_method", "run_meta", "table_files"]
