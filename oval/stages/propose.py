"""Object proposals: sparse from a detector, dense from a segmentor prompted in uncovered regions."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from oval.adapters.base import Detector, Mask, ModelError, Segmentor
from oval.config import ProposeConfig
from oval.ids import object_id
from oval.imaging import ImageDecodeError
from oval.masks import bbox, encode_rle
from oval.schemas import ProposalRow
from oval.stages.anchor import interior_point
from oval.stages.base import ShardBatch, ShardResult, Stage


def dense_proposals(image: np.ndarray, segmentor: Segmentor, cfg: ProposeConfig) -> list[Mask] | ModelError:
    """Prompt the segmentor at the interior point of each large uncovered region until the budget is spent.

    Every round looks at what no accepted mask covers yet; a region whose prompt gave nothing usable is
    marked as tried, so the loop always ends (budget, rounds, or nothing uncovered left).
    """
    h, w = image.shape[:2]
    prepared = segmentor.prepare(image)
    covered = np.zeros((h, w), bool)
    tried = np.zeros((h, w), np.uint8)  # uint8 so cv2 can draw into it
    accepted: list[Mask] = []
    for _ in range(cfg.dense_max_rounds):
        n, comp, stats, _ = cv2.connectedComponentsWithStats(
            (~(covered | tried.astype(bool))).astype(np.uint8), connectivity=4
        )
        regions = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= cfg.dense_min_area]
        if not regions:
            break
        regions.sort(key=lambda k: (-int(stats[k, cv2.CC_STAT_AREA]), k))
        regions = regions[: cfg.dense_points_per_round]
        points = [interior_point(comp == k) for k in regions]
        for point, result in zip(points, segmentor.segment(prepared, points), strict=True):
            if isinstance(result, ModelError):
                return result
            mask = result.mask
            area = int(mask.sum())
            overlap = float((mask & covered).sum()) / area if area else 1.0
            if area < cfg.dense_min_area or result.score < cfg.dense_min_score or overlap > cfg.dense_max_overlap:
                # Mark what this prompt reached (and the point itself) as tried, not the whole uncovered
                # region: the rest of the region may still hold good objects for the next round.
                tried[mask] = 1
                cv2.circle(tried, point, 3, 1, -1)
                continue
            if len(accepted) < cfg.dense_budget:
                accepted.append(Mask(mask=mask & ~covered, score=result.score))
                covered |= mask
            else:
                return accepted
    return accepted


class ProposeStage(Stage):
    name = "propose"
    version = 2  # 2: dense query points use the deterministic interior point
    output_table = "proposals"
    output_model = ProposalRow
    needs_pixels = True
    primary = "frames"
    record_key = "image_id"

    @property
    def adapter_kinds(self) -> tuple[str, ...]:  # type: ignore[override]
        return ("detector",) if self.run.proposer == "sparse" else ("segmentor",)

    def config(self) -> dict[str, Any]:
        cfg = self.run.propose.model_dump()
        prefix = f"{self.run.proposer}_"
        return {"proposer": self.run.proposer, **{k: v for k, v in cfg.items() if k.startswith(prefix)}}

    def _masks(self, image: np.ndarray) -> list[tuple[np.ndarray, float, str | None]] | ModelError:
        masks = self._raw_masks(image)
        if isinstance(masks, ModelError):
            return masks
        for mask, score, _ in masks:  # an answer that does not fit the image is an error, never a label
            if mask.shape != image.shape[:2] or mask.dtype != bool:
                return ModelError(
                    "parse", f"proposer returned a {mask.dtype} {mask.shape} mask for a {image.shape[:2]} image"
                )
            if not 0.0 <= score <= 1.0 or score != score:
                return ModelError("parse", f"proposer returned score {score!r} outside [0, 1]")
        return masks

    def _raw_masks(self, image: np.ndarray) -> list[tuple[np.ndarray, float, str | None]] | ModelError:
        if self.run.proposer == "sparse":
            detector: Detector = self.adapters["detector"]  # type: ignore[assignment]
            (result,) = detector.detect([image])
            if isinstance(result, ModelError):
                return result
            kept = [d for d in result if int(d.mask.sum()) >= self.run.propose.sparse_min_area]
            return [(d.mask, d.score, d.label) for d in kept[: self.run.propose.sparse_max_detections]]
        result = dense_proposals(image, self.adapters["segmentor"], self.run.propose)  # type: ignore[arg-type]
        if isinstance(result, ModelError):
            return result
        return [(m.mask, m.score, None) for m in result]

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        for frame in batch.frames:
            iid = frame["image_id"]
            image = batch.images.get(iid)
            if isinstance(image, ImageDecodeError):
                out.fail(iid, image.kind, str(image), image_path=frame["image_path"])
                continue
            if image is None:
                out.fail(
                    iid, "missing", f"{frame['image_path']}: image was not loaded", image_path=frame["image_path"]
                )
                continue
            masks = self._masks(image)
            if isinstance(masks, ModelError):
                out.fail_model(iid, masks, frame["image_path"])
                continue
            h, w = image.shape[:2]
            out.count("images")
            for rank, (mask, score, label) in enumerate(masks):
                x, y, bw, bh = bbox(mask)
                out.rows.append(
                    {
                        "image_id": iid,
                        "object_id": object_id(iid, self.run.proposer, rank),
                        "proposer": self.run.proposer,
                        "rank": rank,
                        "width": w,
                        "height": h,
                        "mask_rle": encode_rle(mask),
                        "bbox_x": x,
                        "bbox_y": y,
                        "bbox_w": bw,
                        "bbox_h": bh,
                        "area": int(mask.sum()),
                        "score": round(float(score), 6),
                        "source_label": label,
                    }
                )
        out.count("objects", len(out.rows))
        return out
