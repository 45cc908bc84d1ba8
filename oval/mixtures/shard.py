"""One annotations shard of one run becomes one shard of a mixture (structured rows + conversations)."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from typing import Any

from oval.mixtures.build import build_example, conversation
from oval.mixtures.config import MixConfig
from oval.mixtures.schema import ExampleRow
from oval.mixtures.weighting import repeats
from oval.schemas import to_table
from oval.sharding import RunStore, commit_shard, read_committed, read_marker

EXAMPLES = "examples"


def image_uri(root: str, rel: str) -> str:
    return f"{root.rstrip('/')}/{rel}" if "://" in root else os.path.join(root, rel)


def mix_shard(unit: dict[str, Any], cfg: MixConfig, factors: dict[str, float], out: str, fingerprint: str) -> int:
    """Build and commit mixture shard `unit['index']` from one run's annotations shard; returns its examples."""
    store = RunStore.open(out)
    marker = read_marker(store, EXAMPLES, unit["index"])
    if marker and marker["fingerprint"] == fingerprint:
        return marker["stats"]["rows"]  # committed by an earlier or retried attempt
    run = RunStore.open(unit["run"])
    source = read_marker(run, "annotations", unit["shard_id"])
    if source is None:
        raise FileNotFoundError(f"{unit['run']}/annotations: shard {unit['shard_id']} is not committed")
    rows = read_committed(run, f"annotations/shard-{unit['shard_id']:05d}.parquet", source).to_pylist()
    by_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in rows:
        by_image[row["image_id"]].append(row)
    examples = []
    for image_id, objects in by_image.items():
        first = objects[0]
        image = {
            "image_id": image_id,
            "dataset": first["dataset"],
            "run": unit["run"],
            "image_path": image_uri(unit["root"], first["image_path"]),
        }
        for k in range(repeats(image_id, factors.get(first["dataset"], 1.0), cfg.seed)):
            example = build_example(image, objects, cfg, k)
            if example is not None:
                examples.append(example)
    lines = "".join(json.dumps(conversation(e), ensure_ascii=False) + "\n" for e in examples).encode()
    name = f"shard-{unit['index']:05d}"
    commit_shard(
        store,
        EXAMPLES,
        unit["index"],
        fingerprint,
        {f"{EXAMPLES}/{name}.parquet": to_table(ExampleRow, examples), f"conversations/{name}.jsonl": lines},
        {"rows": len(examples), "images": len(by_image), "source": f"{unit['run']}#{unit['shard_id']}"},
    )
    return len(examples)


__all__ = ["EXAMPLES", "image_uri", "mix_shard"]
