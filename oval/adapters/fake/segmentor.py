"""A fake promptable segmentor: grows a region of similar colour from each query point."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from oval.adapters.base import Mask, ModelError
from oval.adapters.fake.vision import grow_region


class FakeSegmentor:
    def __init__(self, tolerance: int = 10) -> None:
        self.tolerance = tolerance

    def identity(self) -> dict[str, Any]:
        return {"kind": "fake-segmentor", "version": 1, "tolerance": self.tolerance}

    def prepare(self, image: np.ndarray) -> np.ndarray:
        # The analogue of SAM's image embedding: a denoised copy computed once per image.
        return cv2.medianBlur(image, 3)

    def segment(self, prepared: np.ndarray, points: list[tuple[int, int]]) -> list[Mask | ModelError]:
        out: list[Mask | ModelError] = []
        for x, y in points:
            mask = grow_region(prepared, x, y, self.tolerance)
            area = int(mask.sum())
            ys, xs = np.nonzero(mask)
            extent = area / float((np.ptp(xs) + 1) * (np.ptp(ys) + 1)) if area else 0.0
            out.append(Mask(mask=mask, score=float(np.clip(0.5 + 0.5 * extent, 0.0, 1.0))))
        return out
