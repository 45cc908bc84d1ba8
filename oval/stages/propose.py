"""Object proposals: sparse from a detector, dense from a segmentor prompted in uncovered regions."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from oval.adapters.base import Detector, ModelError, Segmentor
from oval.config import ProposeConfig
from oval.ids import object_id
from oval.imaging import ImageDecodeError
from oval.masks import BoxMask, MaskLike, box_mask, encode_box_rle, mask_area, overlap_area
from oval.schemas import ProposalRow
from oval.stages.base import ShardBatch, ShardResult, Stage


def query_points(free: np.ndarray, cfg: ProposeConfig, rng: np.random.Generator) -> list[tuple[int, int]]:
    """Up to dense_points_per_round query points (x, y) in the uncovered regions of at least dense_min_area.

    Points are drawn uniformly over those regions' pixels (so a large region gets several and a small one
    its share), kept off region borders where the region is thick enough, and at least dense_point_spacing
    apart. Erosion rather than a distance transform: integer morphology gives every worker the same points.
    """
    free = free.view(np.uint8) if free.dtype == bool else (free != 0).view(np.uint8)  # 0/1: counted below
    n, comp, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=4)
    keep = stats[:, cv2.CC_STAT_AREA] >= cfg.dense_min_area
    keep[0] = False  # label 0 is what is already covered or tried
    if not keep.any():
        return []
    # Every free pixel has a label above 0, so with every region kept the regions are the free pixels.
    regions = free if keep[1:].all() else np.take(keep, comp).view(np.uint8)
    core = cv2.erode(regions, np.ones((5, 5), np.uint8))
    pool = core if cv2.countNonZero(core) else regions  # every region thin: any of its pixels will do
    h, w = free.shape
    per_row = cv2.reduce(pool, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()
    ends = np.cumsum(per_row, dtype=np.int64)  # pool pixels up to the end of each row
    # The same draws as rng.choice(np.flatnonzero(pool), size): choice takes indices into the array it is
    # given, so index k here is the k-th pool pixel in row-major order, found without listing every pixel.
    draws = rng.choice(int(ends[-1]), size=min(int(ends[-1]), 64 * cfg.dense_points_per_round))
    rows = np.searchsorted(ends, draws, side="right")
    spacing = cfg.dense_point_spacing * max(h, w)
    chosen: list[tuple[int, int]] = []
    for k, y in zip(draws.tolist(), rows.tolist(), strict=True):
        x = int(np.flatnonzero(pool[y])[k - (int(ends[y]) - int(per_row[y]))])
        if all((x - cx) ** 2 + (y - cy) ** 2 >= spacing**2 for cx, cy in chosen):
            chosen.append((x, y))
            if len(chosen) == cfg.dense_points_per_round:
                break
    return chosen


def _misfit(mask: MaskLike, shape: tuple[int, ...]) -> ModelError | None:
    """Why a proposer's mask cannot be one of the image's masks, if it cannot."""
    if isinstance(mask, BoxMask):
        x, y, w, h = mask.box
        inside = x >= 0 and y >= 0 and x + w <= mask.width and y + h <= mask.height
        if mask.shape != shape or mask.crop.dtype != bool or not inside:
            return ModelError(
                "parse",
                f"proposer returned a {mask.crop.dtype} {w}x{h} box at ({x}, {y}) of a {mask.shape} mask for a "
                f"{shape} image",
            )
        return None
    if mask.shape != shape or mask.dtype != bool:
        return ModelError("parse", f"proposer returned a {mask.dtype} {mask.shape} mask for a {shape} image")
    return None


def dense_proposals(
    image: np.ndarray, segmentor: Segmentor, cfg: ProposeConfig
) -> list[tuple[BoxMask, float]] | ModelError:
    """The paper's dense proposer: sample query points in regions no mask covers yet, prompt the segmentor,
    and repeat until the proposal budget is reached. Returns each accepted mask (what it adds to the masks
    before it) with its score.

    A prompt whose mask is unusable (too small, low quality, mostly on covered pixels) marks what it reached
    and the neighbourhood of its point as tried, so every prompt shrinks the free area: the loop ends at the
    budget or when no uncovered region of dense_min_area is left. dense_max_rounds is only a safety bound.
    Each answer is scanned once for its box; its area, overlap and marks are computed inside the box.
    """
    h, w = image.shape[:2]
    prepared = segmentor.prepare(image)
    rng = np.random.default_rng(cfg.dense_seed)
    covered = np.zeros((h, w), bool)
    tried = np.zeros((h, w), np.uint8)  # uint8 so cv2 can draw into it
    radius = max(3, int(cfg.dense_point_spacing * max(h, w) / 2))
    accepted: list[tuple[BoxMask, float]] = []
    for _ in range(cfg.dense_max_rounds):
        points = query_points(~(covered | tried.astype(bool)), cfg, rng)
        if not points:
            break
        for point, result in zip(points, segmentor.segment(prepared, points), strict=True):
            if isinstance(result, ModelError):
                return result
            misfit = _misfit(result.mask, (h, w))
            if misfit is not None:
                return misfit
            mask = BoxMask.of(result.mask)
            x, y, bw, bh = mask.box
            under = covered[y : y + bh, x : x + bw]  # a view: covered changes through it
            area = mask_area(mask.crop)
            overlap = overlap_area(mask.crop, under) / area if area else 1.0
            if area < cfg.dense_min_area or result.score < cfg.dense_min_score or overlap > cfg.dense_max_overlap:
                # Mark what this prompt reached (and around the point), not the whole uncovered region:
                # the rest of the region may still hold good objects for the next round.
                tried[y : y + bh, x : x + bw][mask.crop] = 1
                cv2.circle(tried, point, radius, 1, -1)
                continue
            accepted.append((BoxMask(mask.crop & ~under, x, y, h, w).tight(), result.score))
            under |= mask.crop
            if len(accepted) == cfg.dense_budget:
                return accepted
    return accepted


class ProposeStage(Stage):
    name = "propose"
    version = 3  # 3: dense query points sampled in uncovered regions until the budget; sparse uncapped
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

    def _masks(self, image: np.ndarray) -> list[tuple[BoxMask, float, str | None]] | ModelError:
        """The image's proposals, each mask as its box, or the proposer's error: an answer that does not fit
        the image is an error, never a label."""
        if self.run.proposer == "sparse":
            detector: Detector = self.adapters["detector"]  # type: ignore[assignment]
            (result,) = detector.detect([image])
            if isinstance(result, ModelError):
                return result
            kept = [d for d in result if mask_area(d.mask) >= self.run.propose.sparse_min_area]
            cap = self.run.propose.sparse_max_detections
            kept = kept if cap is None else kept[:cap]
            for d in kept:
                if (misfit := _misfit(d.mask, image.shape[:2])) is not None:
                    return misfit
            masks = [(box_mask(d.mask).tight(), d.score, d.label) for d in kept]
        else:
            dense = dense_proposals(image, self.adapters["segmentor"], self.run.propose)  # type: ignore[arg-type]
            if isinstance(dense, ModelError):
                return dense
            masks = [(mask, score, None) for mask, score in dense]
        for _, score, _ in masks:
            if not 0.0 <= score <= 1.0 or score != score:
                return ModelError("parse", f"proposer returned score {score!r} outside [0, 1]")
        return masks

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        for frame in batch.frames:
            self._propose_frame(frame, batch, out)
            batch.progress(1)
        out.count("objects", len(out.rows))
        return out

    def _propose_frame(self, frame: dict[str, Any], batch: ShardBatch, out: ShardResult) -> None:
        """One frame's proposal rows into `out`, or its error."""
        iid = frame["image_id"]
        image = batch.images.get(iid)
        if isinstance(image, ImageDecodeError):
            out.fail(iid, image.kind, str(image), image_path=frame["image_path"])
            return
        if image is None:
            out.fail(iid, "missing", f"{frame['image_path']}: image was not loaded", image_path=frame["image_path"])
            return
        masks = self._masks(image)
        if isinstance(masks, ModelError):
            out.fail_model(iid, masks, frame["image_path"])
            return
        h, w = image.shape[:2]
        out.count("images")
        for rank, (mask, score, label) in enumerate(masks):
            x, y, bw, bh = mask.box
            out.rows.append(
                {
                    "image_id": iid,
                    "object_id": object_id(iid, self.run.proposer, rank),
                    "proposer": self.run.proposer,
                    "rank": rank,
                    "width": w,
                    "height": h,
                    "mask_rle": encode_box_rle(mask),
                    "bbox_x": x,
                    "bbox_y": y,
                    "bbox_w": bw,
                    "bbox_h": bh,
                    "area": mask_area(mask.crop),
                    "score": round(float(score), 6),
                    "source_label": label,
                }
            )
