"""What one (stage, shard) needs: nothing, a full computation, or a delta (only some records).

The one decision shared by the driver (planning, the summary, `oval status`) and the worker (just before it
computes). A committed shard records the sha256 of every input shard it was computed from. If an input
changed only by a merge (a `resume --failed-only` added the rows of records that had failed), the shard is
brought up to date by computing just the new records; if an input was recomputed from scratch, the shard
is recomputed too; a stage whose config, code or model changed has a new fingerprint and starts over.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from oval.rundir import MARKER_VERSION, BadMarker, Marker, Markers
from oval.stages import Stage

Action = Literal["skip", "full", "delta", "blocked"]
MAX_LINEAGE = 32  # merges remembered per shard; more than this many failed-only retries forces a full recompute


@dataclass
class ShardState:
    action: Action
    reason: str
    marker: Marker | None = None  # the stage's own current marker, if any
    inputs: dict[str, str] = field(default_factory=dict)  # input table -> sha256 of its shard now
    changed: list[str] = field(default_factory=list)  # inputs that differ from what the marker recorded
    retry_failed: bool = False  # a delta that retries the stage's own failed records
    corrupt: bool = False  # the committed files no longer match their marker, or the marker is unreadable
    stale: bool = False  # committed under another fingerprint (config, code or model changed)


def input_state(
    markers: Markers, stage: Stage, shard_id: int, fingerprints: dict[str, str]
) -> tuple[dict[str, str], dict[str, list[str]]] | str:
    """(sha256 of each input shard, the shas each was merged from), or why an input is not ready."""
    shas: dict[str, str] = {}
    lineage: dict[str, list[str]] = {}
    for table in ("frames", *stage.reads):
        marker = markers.current(table, shard_id, fingerprints[table])
        if marker is None:
            return f"waits for {table}"
        shas[table] = marker.data_sha
        lineage[table] = marker.lineage
    return shas, lineage


def shard_state(
    markers: Markers,
    stage: Stage,
    shard_id: int,
    fingerprints: dict[str, str],
    retry_failed: bool = False,
    deep: bool = False,
) -> ShardState:
    table = stage.output_table
    try:
        marker = markers.get(table, shard_id)
    except BadMarker as exc:
        ready = input_state(markers, stage, shard_id, fingerprints)
        inputs = ready[0] if isinstance(ready, tuple) else {}
        return ShardState("full" if inputs else "blocked", str(exc), inputs=inputs, corrupt=True)
    stale = marker is not None and (marker.version != MARKER_VERSION or marker.fingerprint != fingerprints[table])
    ready = input_state(markers, stage, shard_id, fingerprints)
    if isinstance(ready, str):
        return ShardState("blocked", ready, stale=stale)
    inputs, lineage = ready
    if marker is None:
        return ShardState("full", "not computed yet", inputs=inputs)
    if stale:
        return ShardState("full", "config, code or model changed", inputs=inputs, stale=True)
    problem = markers.files_problem(marker, deep)
    if problem:
        return ShardState("full", problem, inputs=inputs, corrupt=True)
    changed = [t for t in inputs if marker.inputs.get(t) != inputs[t]]
    retry = retry_failed and marker.errors > 0
    if not changed and not retry:
        return ShardState("skip", "done", marker, inputs)
    if any(marker.inputs.get(t) not in lineage[t] for t in changed):
        return ShardState("full", f"{', '.join(changed)} recomputed", marker, inputs, changed)
    if stage.retry_scope == "shard":
        why = f"{', '.join(changed)} gained records" if changed else "retrying failed records"
        return ShardState("full", why, marker, inputs, changed)
    why = "retrying failed records" if retry else "new input records"
    return ShardState("delta", why, marker, inputs, changed, retry)


__all__ = ["MAX_LINEAGE", "ShardState", "input_state", "shard_state"]
