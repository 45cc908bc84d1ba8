"""A fake open-vocabulary detector: connected blobs of one named colour, scored by compactness.

Each blob is measured and returned inside its bounding box (a `BoxMask`): a noisy 12-megapixel photo has
hundreds of blobs, and a whole-frame mask each (12 MB apiece, and passes over the frame to measure it) took
minutes and over 8 GB per image."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from oval.adapters.base import Detection, ModelError
from oval.adapters.fake.vision import category_scores, features, quantize
from oval.masks import BoxMask


class FakeDetector:
    def __init__(self, min_area: int = 400, max_area_fraction: float = 0.2, max_detections: int | None = None) -> None:
        self.min_area = min_area
        self.max_area_fraction = max_area_fraction
        self.max_detections = max_detections

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "fake-detector",
            "version": 1,
            "min_area": self.min_area,
            "max_area_fraction": self.max_area_fraction,
            "max_detections": self.max_detections,
        }

    def _detect_one(self, image: np.ndarray) -> list[Detection]:
        labels = quantize(image)
        h, w = labels.shape
        found = []
        for colour_index in np.unique(labels):
            n, comp, stats, _ = cv2.connectedComponentsWithStats(
                (labels == colour_index).astype(np.uint8), connectivity=4
            )
            for k in range(1, n):
                area = int(stats[k, cv2.CC_STAT_AREA])
                if area < self.min_area or area > self.max_area_fraction * h * w:
                    continue
                x, y, bw, bh = (
                    int(stats[k, c])
                    for c in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT)
                )
                mask = BoxMask(comp[y : y + bh, x : x + bw] == k, x, y, h, w)
                extent = area / float(bw * bh)
                score = float(np.clip(0.4 + 0.5 * extent + 0.1 * min(1.0, area / 20000), 0.0, 1.0))
                label = category_scores(features(image, mask))[0][1]
                found.append((score, y, x, mask, label))
        found.sort(key=lambda t: (-t[0], t[1], t[2]))
        return [Detection(mask=m, score=s, label=lab) for s, _, _, m, lab in found[: self.max_detections]]

    def detect(self, images: list[np.ndarray]) -> list[list[Detection] | ModelError]:
        return [self._detect_one(image) for image in images]
