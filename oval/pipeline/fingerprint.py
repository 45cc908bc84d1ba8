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


def frames_fingerprint(run: RunConfig) -> str:
    # The limit is not in it: a frames shard whose content changed is rewritten and its downstream markers dropped.
    return stable_hash("frames", FRAMES_VERSION, run.dataset, run.root, run.shard_size, length=32)


def stage_fingerprints(run: RunConfig) -> dict[str, str]:
    """Fingerprint of every table of the run, keyed by table name."""
    fps = {"frames": frames_fingerprint(run)}
    for stage_cls in STAGES:
        stage = stage_cls(run)
        adapters = build_adapters(stage.adapter_kinds, run)
        identity = {kind: adapters[kind].identity() for kind in sorted(adapters)}
        upstream = {t: fps[t] for t in ("frames", *stage.reads)}
        fps[stage.output_table] = stable_hash(
            stage.name,
            stage.version,
            _canonical(stage.config()),
            _canonical(identity),
            _canonical(upstream),
            run.seed,
            length=32,
        )
    return fps


def fingerprint_inputs(run: RunConfig) -> dict[str, Any]:
    """What went into the fingerprints, stored in run.json so a user can see why a stage reran."""
    return {"oval_version": __version__, "config": run.model_dump(mode="json")}
