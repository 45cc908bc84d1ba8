"""What one (stage, shard) needs: nothing, a full computation, or a delta (only some records).

The one decision shared by the driver (planning, `oval status`) and the worker (just before it computes).
A committed shard records the sha256 of every input shard it was computed from. If an input changed
only by a merge (a `resume --failed-only` added the rows of records that had failed), the shard is
brought up to date by computing just the new records; if an input was recomputed from scratch, the shard
is recomputed too; a stage whose config, code or model changed has a new fingerprint and starts over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from oval.sharding import MARKER_VERSION, RunStore, check_files, data_sha, read_marker
from oval.stages import Stage

Action = Literal["skip", "full", "delta", "blocked"]
MAX_LINEAGE = 32  # merges remembered per shard; more than this many failed-only retries forces a full recompute


@dataclass
class ShardState:
    action: Action
    reason: str
    marker: dict[str, Any] | None = None  # the stage's own current marker, if any
    inputs: dict[str, str] = field(default_factory=dict)  # input table -> sha256 of its shard now
    changed: list[str] = field(default_factory=list)  # inputs that differ from what the marker recorded
    retry_failed: bool = False  # a delta that retries the stage's own failed records
    corrupt: bool = False  # the committed files no longer match their marker
    stale: bool = False  # committed under another fingerprint (config, code or model changed)


def input_state(
    store: RunStore, stage: Stage, shard_id: int, fingerprints: dict[str, str]
) -> tuple[dict[str, str], dict[str, list[str]]] | str:
    """(sha256 of each input shard, the shas each was merged from), or why an input is not ready."""
    shas: dict[str, str] = {}
    lineage: dict[str, list[str]] = {}
    for table in ("frames", *stage.reads):
        marker = read_marker(store, table, shard_id)
        if marker is None or marker.get("fingerprint") != fingerprints[table]:
            return f"waits for {table}"
        shas[table] = data_sha(marker)
        lineage[table] = marker.get("lineage", [])
    return shas, lineage


def shard_state(
    store: RunStore,
    stage: Stage,
    shard_id: int,
    fingerprints: dict[str, str],
    retry_failed: bool = False,
    deep: bool = False,
) -> ShardState:
    marker = read_marker(store, stage.output_table, shard_id)
    stale = marker is not None and (
        marker.get("version") != MARKER_VERSION or marker.get("fingerprint") != fingerprints[stage.output_table]
    )
    ready = input_state(store, stage, shard_id, fingerprints)
    if isinstance(ready, str):
        return ShardState("blocked", ready, stale=stale)
    inputs, lineage = ready
    if marker is None:
        return ShardState("full", "not computed yet", inputs=inputs)
    if stale:
        return ShardState("full", "config, code or model changed", inputs=inputs, stale=True)
    problem = check_files(store, marker, deep)
    if problem:
        return ShardState("full", problem, inputs=inputs, corrupt=True)
    recorded = marker.get("inputs", {})
    changed = [t for t in inputs if recorded.get(t) != inputs[t]]
    retry = retry_failed and marker["stats"].get("errors", 0) > 0
    if not changed and not retry:
        return ShardState("skip", "done", marker, inputs)
    if any(recorded.get(t) not in lineage[t] for t in changed):
        return ShardState("full", f"{', '.join(changed)} recomputed", marker, inputs, changed)
    if stage.retry_scope == "shard":
        why = f"{', '.join(changed)} gained records" if changed else "retrying failed records"
        return ShardState("full", why, marker, inputs, changed)
    why = "retrying failed records" if retry else "new input records"
    return ShardState("delta", why, marker, inputs, changed, retry)


__all__ = ["MAX_LINEAGE", "ShardState", "input_state", "shard_state"]
