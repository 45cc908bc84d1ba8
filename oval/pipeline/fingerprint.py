"""Stage fingerprints: everything that determines a stage's output, hashed.

A stage's fingerprint covers its name and code version, the config fields that change its output, its
adapters' identity, and the fingerprints of the tables it reads, so a change invalidates that stage and
everything downstream and nothing upstream.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel

from oval import __version__
from oval.adapters import build_adapters
from oval.config import RunConfig
from oval.ids import stable_hash
from oval.stages import STAGES

FRAMES_VERSION = 2  # 2: camera, size, pose, intrinsics and byte ranges on frames


def _canonical(value: Any) -> str:
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    return json.dumps(value, sort_keys=True, default=str)


def _json(value: Any) -> Any:
    """`value` as the JSON that `_canonical` hashes, so a stored part hashes to the same string."""
    return json.loads(_canonical(value))


def fingerprint_parts(run: RunConfig) -> dict[str, dict[str, Any]]:
    """What each table's fingerprint hashes, by table, as JSON: run.json keeps it, so the next plan can say
    what changed when a table is computed again (`oval.pipeline.changes`)."""
    # The limit is not in it: a frames shard whose content changed is rewritten and its downstream markers dropped.
    parts = {
        "frames": {"version": FRAMES_VERSION, "dataset": run.dataset, "root": run.root, "shard_size": run.shard_size}
    }
    fps = {"frames": _hash("frames", parts["frames"])}
    for stage_cls in STAGES:
        stage = stage_cls(run)
        adapters = build_adapters(stage.adapter_kinds, run)
        table = stage.output_table
        parts[table] = {
            "stage": stage.name,
            "version": stage.version,
            "config": _json(stage.config()),
            "adapters": _json({kind: adapters[kind].identity() for kind in sorted(adapters)}),
            "upstream": {t: fps[t] for t in ("frames", *stage.reads)},
            "seed": run.seed,
        }
        fps[table] = _hash(table, parts[table])
    return parts


def _hash(table: str, part: dict[str, Any]) -> str:
    if table == "frames":
        return stable_hash("frames", part["version"], part["dataset"], part["root"], part["shard_size"], length=32)
    return stable_hash(
        part["stage"],
        part["version"],
        _canonical(part["config"]),
        _canonical(part["adapters"]),
        _canonical(part["upstream"]),
        part["seed"],
        length=32,
    )


def fingerprints_of(parts: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Every table's fingerprint from its parts (`fingerprint_parts`)."""
    return {table: _hash(table, part) for table, part in parts.items()}


def stage_fingerprints(run: RunConfig) -> dict[str, str]:
    """Fingerprint of every table of the run, keyed by table name."""
    return fingerprints_of(fingerprint_parts(run))


def fingerprint_inputs(run: RunConfig) -> dict[str, Any]:
    """What went into the fingerprints, stored in run.json so a user can see why a stage reran."""
    return {"oval_version": __version__, "config": run.model_dump(mode="json")}
