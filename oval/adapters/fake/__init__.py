"""Deterministic fakes of every adapter: CPU only, computed from the pixels, sometimes wrong on purpose."""

from __future__ import annotations

from oval.adapters.base import Adapter
from oval.adapters.fake.captioner import FakeCaptioner
from oval.adapters.fake.condenser import FakeCondenser
from oval.adapters.fake.detector import FakeDetector
from oval.adapters.fake.judge import FakeJudge
from oval.adapters.fake.pools import FakePoolSource
from oval.adapters.fake.segmentor import FakeSegmentor
from oval.config import RunConfig


def build_fake(kind: str, run: RunConfig) -> Adapter:
    if run.fake.instant:
        from oval.adapters.fake.instant import INSTANT

        return INSTANT[kind]()
    if kind == "detector":
        return FakeDetector(min_area=run.propose.sparse_min_area, max_detections=run.propose.sparse_max_detections)
    if kind == "segmentor":
        return FakeSegmentor()
    if kind == "captioner":
        return FakeCaptioner(run.fake.caption_category_error_rate, run.fake.caption_colour_error_rate)
    if kind == "condenser":
        return FakeCondenser()
    if kind == "judge":
        return FakeJudge(run.judge, noise=run.fake.judge_noise)
    if kind == "pools":
        return FakePoolSource()
    raise ValueError(f"unknown adapter kind {kind!r}")


__all__ = [
    "FakeCaptioner",
    "FakeCondenser",
    "FakeDetector",
    "FakeJudge",
    "FakePoolSource",
    "FakeSegmentor",
    "build_fake",
]
