"""Small builders for stage tests: configs and batches without Ray or a run directory."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from oval.adapters import build_adapters
from oval.config import RunConfig
from oval.ids import image_id
from oval.stages import ShardBatch, Stage


def run_config(**overrides) -> RunConfig:
    return RunConfig.model_validate({"dataset": "demo", "root": "/nonexistent", "run_dir": "/tmp/unused", **overrides})


def make_stage(stage_cls: type[Stage], **overrides) -> Stage:
    stage = stage_cls(run_config(**overrides))
    stage.setup(build_adapters(stage.adapter_kinds, stage.run))
    return stage


def frames_for(images: list[np.ndarray]) -> list[dict]:
    return [
        {
            "dataset": "demo",
            "image_id": image_id("demo", f"img{i}.png"),
            "image_path": f"img{i}.png",
            "split": None,
            "scene": None,
            "frame_index": i,
        }
        for i in range(len(images))
    ]


def batch(images: list[np.ndarray], **tables: list[dict]) -> ShardBatch:
    frames = frames_for(images)
    return ShardBatch(
        shard_id=0,
        frames=frames,
        tables={name: pa.Table.from_pylist(rows) for name, rows in tables.items()},
        images={f["image_id"]: img for f, img in zip(frames, images, strict=True)},
    )
