"""The quality gate: a VLM judge accepts or rejects each object; near-duplicates are rejected unjudged."""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from typing import Any, get_args

import numpy as np

from oval.adapters.base import Judge, JudgeRequest, ModelError
from oval.config import JudgeConfig
from oval.imaging import ImageDecodeError
from oval.schemas import JudgmentRow
from oval.stages.base import ShardBatch, ShardResult, Stage
from oval.text import clean_text

MAX_REASON_CHARS = 500


def near_duplicates(objects: list[dict[str, Any]], labels: dict[str, str], distance: int) -> dict[str, str]:
    """object_id -> id of the earlier object it duplicates (same label, anchors closer than `distance`).

    Objects come in proposal rank order, so the higher-ranked proposal of a pair is the one kept.
    """
    kept: list[dict[str, Any]] = []
    duplicate_of: dict[str, str] = {}
    for obj in objects:
        label = labels[obj["object_id"]]
        match = next(
            (
                k
                for k in kept
                if labels[k["object_id"]] == label
                and math.hypot(k["anchor_x"] - obj["anchor_x"], k["anchor_y"] - obj["anchor_y"]) < distance
            ),
            None,
        )
        if match is None:
            kept.append(obj)
        else:
            duplicate_of[obj["object_id"]] = match["object_id"]
    return duplicate_of


class JudgeStage(Stage):
    name = "judge"
    output_table = "judgments"
    output_model = JudgmentRow
    reads = ("objects", "descriptions")
    primary = "descriptions"
    retry_scope = "image"
    needs_pixels = True
    adapter_kinds = ("judge",)

    def config(self) -> JudgeConfig:
        return self.run.judge

    def shard_stats(self, rows: list[dict[str, Any]]) -> dict[str, int]:
        counts = Counter(r["verdict"] for r in rows)
        verdicts = {v: counts.get(v, 0) for v in get_args(JudgmentRow.model_fields["verdict"].annotation)}
        return {**super().shard_stats(rows), **verdicts, "suppressed": sum(bool(r["suppressed"]) for r in rows)}

    def records(self, batch: ShardBatch) -> list[str]:
        # An object whose anchor failed has a description but nothing to judge; it is in anchor's errors.
        anchored = {o["object_id"] for o in batch.rows("objects")}
        return [d["object_id"] for d in batch.rows("descriptions") if d["object_id"] in anchored]

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        cfg = self.run.judge
        described = {d["object_id"]: d for d in batch.rows("descriptions")}
        by_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for obj in batch.rows("objects"):
            if obj["object_id"] in described:  # objects whose description failed are already in errors
                by_image[obj["image_id"]].append(obj)
        judge: Judge = self.adapters["judge"]  # type: ignore[assignment]
        work: list[tuple[np.ndarray, list[JudgeRequest]]] = []
        for iid, objects in by_image.items():
            image = batch.images.get(iid)
            if image is None or isinstance(image, ImageDecodeError):
                for obj in objects:
                    out.fail(obj["object_id"], "decode", f"image {iid} could not be decoded for judge")
                batch.progress(len(objects))
                continue
            labels = {o["object_id"]: described[o["object_id"]]["label"] for o in objects}
            duplicates = near_duplicates(objects, labels, cfg.dedup_distance) if cfg.dedup else {}
            for oid, original in duplicates.items():
                out.rows.append(
                    {
                        "object_id": oid,
                        "verdict": "reject",
                        "reason": f"near-duplicate of {original}",
                        "suppressed": True,
                    }
                )
            out.count("suppressed", len(duplicates))
            out.unrequested += len(duplicates)
            out.count("reject", len(duplicates))  # suppressed duplicates are rejections too
            batch.progress(len(duplicates))
            todo = [o for o in objects if o["object_id"] not in duplicates]
            requests = [
                JudgeRequest(
                    object_id=o["object_id"],
                    anchor_px=(o["anchor_px_x"], o["anchor_px_y"]),
                    anchor=(o["anchor_x"], o["anchor_y"]),
                    label=labels[o["object_id"]],
                    description=described[o["object_id"]]["description"],
                )
                for o in todo
            ]
            work.append((image, requests))
        # One batch for the whole shard (the real judge keeps many requests in flight).
        answers = judge.judge_many(work, batch.progress)
        for (_, requests), verdicts in zip(work, answers, strict=True):
            for req, verdict in zip(requests, verdicts, strict=True):
                if isinstance(verdict, ModelError):
                    out.fail_model(req.object_id, verdict)
                    continue
                reason = clean_text(verdict.reason, MAX_REASON_CHARS)
                out.rows.append(
                    {"object_id": req.object_id, "verdict": verdict.verdict, "reason": reason, "suppressed": False}
                )
                out.count(verdict.verdict)
        out.count("objects", len(out.rows))
        return out
