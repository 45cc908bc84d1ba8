"""Zero-cost fakes for the overhead benchmark: fixed answers at once, but the same encoding work as the real
adapters (an RGBA PNG per mask for the captioner, a JPEG per image for the judge), so what the benchmark
measures is OVAL's own cost, not the fakes' pixel analysis."""

from __future__ import annotations

from typing import Any

import numpy as np

from oval.adapters.base import Captioner, Condensed, Detection, Judge, JudgeRequest, Mask, Pools, Verdict
from oval.adapters.real.chat import jpeg_data_url
from oval.adapters.real.dam_view import RequestImages
from oval.config import CaptionerEndpointConfig
from oval.masks import MaskLike

VIEW_SIZE = CaptionerEndpointConfig.model_fields["view_size"].default
VIEW_STEPS = CaptionerEndpointConfig.model_fields["view_steps"].default

BOXES = [
    (0.1, 0.1, 0.3, 0.3),
    (0.4, 0.1, 0.6, 0.35),
    (0.7, 0.1, 0.9, 0.3),
    (0.1, 0.5, 0.3, 0.8),
    (0.4, 0.5, 0.6, 0.85),
    (0.7, 0.5, 0.95, 0.8),
    (0.3, 0.85, 0.7, 0.98),
]


class InstantDetector:
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-detector", "version": 1}

    def detect(self, images: list[np.ndarray]) -> list[list[Detection]]:
        out = []
        for image in images:
            h, w = image.shape[:2]
            dets = []
            for k, (x0, y0, x1, y1) in enumerate(BOXES):
                mask = np.zeros((h, w), bool)
                mask[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)] = True
                dets.append(Detection(mask=mask, score=0.9 - 0.01 * k, label="box"))
            out.append(dets)
        return out


class InstantSegmentor:
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-segmentor", "version": 2}

    def prepare(self, image: np.ndarray) -> np.ndarray:
        return image

    def segment(self, prepared: np.ndarray, points: list[tuple[int, int]]) -> list[Mask]:
        h, w = prepared.shape[:2]
        r = max(20, round(20 * min(h, w) / 480))  # the same share of any frame as 40 px squares of 640x480
        out = []
        for x, y in points:
            mask = np.zeros((h, w), bool)
            mask[max(0, y - r) : y + r, max(0, x - r) : x + r] = True
            out.append(Mask(mask=mask, score=0.9))
        return out


class InstantCaptioner(Captioner):
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-captioner", "version": 1}

    def describe(self, image: np.ndarray, masks: list[MaskLike]) -> list[str]:
        images = RequestImages(image, masks, VIEW_SIZE, VIEW_STEPS)
        for k in range(len(masks)):  # what DAM's requests cost to build, at the real adapter's default views
            images.url(k)
        return ["A medium-sized gray box in the middle of the image."] * len(masks)


class InstantCondenser:
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-condenser", "version": 1}

    def condense(self, texts: list[str]) -> list[Condensed]:
        return [Condensed(label="gray box", description="A gray box.") for _ in texts]


class InstantJudge(Judge):
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-judge", "version": 1}

    def judge(self, image: np.ndarray, requests: list[JudgeRequest]) -> list[Verdict]:
        if requests:  # what Qwen3-VL's requests cost to build: one JPEG per image, as the real judge sends
            jpeg_data_url(image)
        return [Verdict(verdict="accept", reason="fixed answer") for _ in requests]


class InstantPools:
    def identity(self) -> dict[str, Any]:
        return {"kind": "instant-pools", "version": 1}

    def pools(self, labels: list[str]) -> list[Pools]:
        return [Pools(hard_negatives=["crate"], synonyms=["container"]) for _ in labels]


INSTANT = {
    "detector": InstantDetector,
    "segmentor": InstantSegmentor,
    "captioner": InstantCaptioner,
    "condenser": InstantCondenser,
    "judge": InstantJudge,
    "pools": InstantPools,
}
