"""Anchors: each mask becomes one 2D point, the most interior mask pixel, in 0-1000 image coordinates."""

from __future__ import annotations

import math

import cv2
import numpy as np

from oval.config import AnchorConfig
from oval.masks import MaskLike, box_mask
from oval.schemas import ObjectRow
from oval.stages.base import ShardBatch, ShardResult, Stage


def interior_point(mask: MaskLike) -> tuple[int, int]:
    """The most interior pixel (x, y): distance-transform maximum, first in row-major order on ties."""
    x, y, _ = _interior(mask)
    return x, y


def _interior(mask: MaskLike) -> tuple[int, int, float]:
    """The most interior pixel and its depth, over the mask's box only (outside it is background: the same
    answer, less work). The stage reads each mask as a `BoxMask`, decoded over its box alone."""
    boxed = box_mask(mask)
    padded = np.pad(boxed.crop.view(np.uint8), 1)  # the image border counts as the mask's boundary
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    # The exact transform's values are square roots of integers, but OpenCV's SIMD paths round the last bits
    # differently from process to process, which flips ties. Rounded squares are exact integers, so the
    # maximum (and the row-major tie-break) is the same on every worker.
    squared = np.rint(dist.astype(np.float64) ** 2).astype(np.int64)
    y, x = np.unravel_index(int(np.argmax(squared)), squared.shape)
    return int(x) + boxed.x, int(y) + boxed.y, float(np.sqrt(squared[y, x]))


def _depth_at(mask: MaskLike, x: int, y: int) -> float:
    """The distance from pixel (x, y) to the mask's boundary (0 outside it), over the mask's box only:
    every path to a background pixel outside the box crosses the zero ring padded around it."""
    boxed = box_mask(mask)
    x0, y0, w, h = boxed.box
    if not (x0 <= x < x0 + w and y0 <= y < y0 + h):
        return 0.0
    padded = np.pad(boxed.crop.view(np.uint8), 1)
    return float(cv2.distanceTransform(padded, cv2.DIST_L2, 3)[y - y0 + 1, x - x0 + 1])


def normalize(px: int, size: int) -> int:
    """Pixel index -> integer 0-1000 coordinate of the pixel's centre."""
    return int(min(1000, max(0, round((px + 0.5) * 1000.0 / size))))


class AnchorStage(Stage):
    name = "anchor"
    output_table = "objects"
    output_model = ObjectRow
    version = 3  # 2: tie-break on exact integer squared distances; 3: mask bounding box in 0-1000 units
    reads = ("proposals",)
    primary = "proposals"

    def config(self) -> AnchorConfig:
        return self.run.anchor

    def process(self, batch: ShardBatch) -> ShardResult:
        out = ShardResult()
        for p in batch.rows("proposals"):
            mask = out.proposal_mask(p)  # over its box only: the box of the same pixels propose measured
            if mask is None:
                continue
            if mask.crop.size == 0:
                out.fail(p["object_id"], "empty_mask", "proposal mask is empty")
                continue
            if self.run.anchor.method == "interior":
                x, y, depth = _interior(mask)
            else:
                x, y = p["bbox_x"] + p["bbox_w"] // 2, p["bbox_y"] + p["bbox_h"] // 2
                depth = _depth_at(mask, x, y)
            out.rows.append(
                {
                    "image_id": p["image_id"],
                    "object_id": p["object_id"],
                    # Carried along so later stages never re-read the mask-heavy proposals table.
                    "proposer": p["proposer"],
                    "width": p["width"],
                    "height": p["height"],
                    "score": p["score"],
                    "anchor_px_x": x,
                    "anchor_px_y": y,
                    "anchor_x": normalize(x, p["width"]),
                    "anchor_y": normalize(y, p["height"]),
                    "interior_distance": round(depth, 4),
                    "area_fraction": round(p["area"] / float(p["width"] * p["height"]), 6),
                    # The box travels with the anchor (no mask does), so scores can test "point inside object".
                    "box_x0": int(math.floor(p["bbox_x"] * 1000 / p["width"])),
                    "box_y0": int(math.floor(p["bbox_y"] * 1000 / p["height"])),
                    "box_x1": int(math.ceil((p["bbox_x"] + p["bbox_w"]) * 1000 / p["width"])),
                    "box_y1": int(math.ceil((p["bbox_y"] + p["bbox_h"]) * 1000 / p["height"])),
                }
            )
        out.count("objects", len(out.rows))
        return out
