"""Corruption pools per object: hard negatives, synonyms, and random distractors.

Hard negatives and synonyms come from the pool adapter (an LLM in production); distractors are drawn from
the labels seen in the shard, with a generator seeded by (run seed, object_id) so they never depend on
scheduling. They exclude the object's own label, its synonyms and its hard negatives.
"""

from __future__ import annotations

from oval.adapters.base import ModelError, PoolSource
from oval.config import PoolsConfig
from oval.ids import rng_for
from oval.schemas import PoolRow
from oval.stages.base import ShardBatch, ShardResult, Stage
from oval.text import clean_text

MAX_POOL_LABEL_CHARS = 80


def _clean(labels: list[str], limit: int, exclude: set[str]) -> list[str]:
    out: list[str] = []
    for label in labels:
        label = clean_text(label, MAX_POOL_LABEL_CHARS).lower()
        if label and label not in exclude and label not in out:
            out.append(label)
    return out[:limit]


class PoolsStage(Stage):
    name = "pools"
    output_table = "pools"
    output_model = PoolRow
    reads = ("descriptions", "judgments")
    primary = "judgments"
    retry_scope = "shard"  # distractors are drawn from the shard's vocabulary
    adapter_kinds = ("pools",)

    def config(self) -> PoolsConfig:
        return self.run.pools

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        cfg = self.run.pools
        judged = {j["object_id"] for j in batch.rows("judgments")}
        objects = [d for d in batch.rows("descriptions") if d["object_id"] in judged]
        vocabulary = sorted({d["label"] for d in objects})
        source: PoolSource = self.adapters["pools"]  # type: ignore[assignment]
        for obj, pools in zip(objects, source.pools([d["label"] for d in objects]), strict=True):
            oid, label = obj["object_id"], obj["label"]
            if isinstance(pools, ModelError):
                out.fail_model(oid, pools)
                continue
            synonyms = _clean(pools.synonyms, cfg.synonyms, {label})
            hard = _clean(pools.hard_negatives, cfg.hard_negatives, {label, *synonyms})
            candidates = [v for v in vocabulary if v not in {label, *synonyms, *hard}]
            rng = rng_for(self.run.seed, "distractors", oid)
            picks = rng.permutation(len(candidates))[: cfg.distractors] if candidates else []
            out.rows.append(
                {
                    "object_id": oid,
                    "hard_negatives": hard,
                    "synonyms": synonyms,
                    "distractors": [candidates[i] for i in picks],
                }
            )
        out.count("objects", len(out.rows))
        return out
