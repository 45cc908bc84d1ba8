"""Deterministic fakes of every adapter: CPU only, computed from the pixels, sometimes wrong on purpose."""

from __future__ import annotations

from oval.adapters.fake.captioner import FakeCaptioner
from oval.adapters.fake.condenser import FakeCondenser
from oval.adapters.fake.detector import FakeDetector
from oval.adapters.fake.judge import FakeJudge
from oval.adapters.fake.pools import FakePoolSource
from oval.adapters.fake.segmentor import FakeSegmentor

__all__ = [
    "FakeCaptioner",
    "FakeCondenser",
    "FakeDetector",
    "FakeJudge",
    "FakePoolSource",
    "FakeSegmentor",
]
