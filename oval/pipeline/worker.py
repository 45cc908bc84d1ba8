"""One stage on one shard: read committed inputs, decode pixels once, process, commit. No Ray here.

`ShardWorker` is what a Ray actor holds (see `execute.py`), and what tests call directly.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

import numpy as np

from oval.adapters import build_adapters
from oval.config import RunConfig
from oval.imaging import ImageDecodeError, read_image
from oval.schemas import ErrorRow, to_table
from oval.sharding import RunStore, commit_shard, is_committed, read_committed, read_marker, shard_name
from oval.stages import STAGES, ShardBatch, Stage

STAGES_BY_NAME = {s.name: s for s in STAGES}


class MissingInput(Exception):
    """An upstream shard a stage needs is not committed under the expected fingerprint."""


def load_table(store: RunStore, table: str, shard_id: int, fingerprint: str):
    marker = read_marker(store, table, shard_id)
    if marker is None or marker.get("fingerprint") != fingerprint:
        raise MissingInput(f"{store.path(table, shard_name(shard_id))}: not committed for the current config")
    return read_committed(store, f"{table}/{shard_name(shard_id)}.parquet", marker)


class ShardWorker:
    """Holds one stage with its adapters (set up once) and runs it shard by shard."""

    def __init__(self, stage_name: str, run: RunConfig, fingerprints: dict[str, str]) -> None:
        self.run = run
        self.fingerprints = fingerprints
        self.store = RunStore.open(run.run_dir)
        self.stage: Stage = STAGES_BY_NAME[stage_name](run)
        self.stage.setup(build_adapters(self.stage.adapter_kinds, run))

    def _images(
        self, frames: list[dict[str, Any]], wanted: set[str] | None
    ) -> dict[str, np.ndarray | ImageDecodeError]:
        images: dict[str, np.ndarray | ImageDecodeError] = {}
        for frame in frames:
            if wanted is not None and frame["image_id"] not in wanted:
                continue
            try:
                images[frame["image_id"]] = read_image(self.run.root, frame["image_path"])
            except ImageDecodeError as exc:
                images[frame["image_id"]] = exc
        return images

    def run_shard(self, shard_id: int) -> dict[str, Any]:
        stage = self.stage
        table = stage.output_table
        fingerprint = self.fingerprints[table]
        if is_committed(self.store, table, shard_id, fingerprint, deep=True):
            return {"shard_id": shard_id, "stage": stage.name, "skipped": True}
        started = time.perf_counter()
        frames = load_table(self.store, "frames", shard_id, self.fingerprints["frames"]).to_pylist()
        tables = {t: load_table(self.store, t, shard_id, self.fingerprints[t]) for t in stage.reads}
        images = {}
        if stage.needs_pixels:
            # Decode only images that still have work: an image with no objects is not decoded again.
            wanted = set(tables[stage.reads[0]].column("image_id").to_pylist()) if stage.reads else None
            images = self._images(frames, wanted)
        result = stage.process(ShardBatch(shard_id=shard_id, frames=frames, tables=tables, images=images))
        errors = [{**e, "stage": stage.name, "shard_id": shard_id} for e in result.errors]
        name = shard_name(shard_id)
        stats = {
            **result.stats,
            "rows": len(result.rows),
            "errors": len(errors),
            "errors_by_kind": dict(Counter(e["error_kind"] for e in errors)),
            "seconds": round(time.perf_counter() - started, 4),
        }
        commit_shard(
            self.store,
            table,
            shard_id,
            fingerprint,
            {
                f"{table}/{name}.parquet": to_table(stage.output_model, result.rows),
                f"errors/{stage.name}/{name}.parquet": to_table(ErrorRow, errors),
            },
            stats,
        )
        return {"shard_id": shard_id, "stage": stage.name, "skipped": False}


__all__ = ["MissingInput", "ShardWorker", "load_table"]
