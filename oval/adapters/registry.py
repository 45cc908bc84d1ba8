"""Adapters by (kind, backend), each built from only the config slices it reads.

A builder names its slices as keyword parameters (`judge`, `fake`, `retry`, `models`, `propose`,
`describe`); `build_adapter` passes exactly those, so an adapter can be made without a whole run, e.g. the
judge ablation's judge from a `JudgeConfig` alone. `build_adapters` is the labeling path: the slices of a
`RunConfig`, and the fault injector around the kinds `fake.fault_kinds` names.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from oval.adapters.base import Adapter
from oval.config import (
    DescribeConfig,
    FakeConfig,
    JudgeConfig,
    ModelsConfig,
    ProposeConfig,
    RetryConfig,
    RunConfig,
)

KINDS = ("detector", "segmentor", "captioner", "condenser", "judge", "pools")
BACKENDS = ("fake", "real")


class MissingModel(ValueError):
    """`adapters: real` without the model a stage needs."""


def _endpoint(models: ModelsConfig, role: str) -> Any:
    source = "condenser" if role == "pools" and models.pools is None else role
    cfg = getattr(models, source)
    if cfg is None:
        raise MissingModel(f"adapters: real needs models.{role} in the models config (see `oval check-models`)")
    return cfg


def _fake(kind: str) -> Callable[..., Adapter]:
    def build(fake: FakeConfig, propose: ProposeConfig, judge: JudgeConfig) -> Adapter:
        from oval.adapters import fake as fakes

        if fake.instant:
            from oval.adapters.fake.instant import INSTANT

            return INSTANT[kind]()
        if kind == "detector":
            return fakes.FakeDetector(min_area=propose.sparse_min_area, max_detections=propose.sparse_max_detections)
        if kind == "segmentor":
            return fakes.FakeSegmentor()
        if kind == "captioner":
            return fakes.FakeCaptioner(fake.caption_category_error_rate, fake.caption_colour_error_rate)
        if kind == "condenser":
            return fakes.FakeCondenser()
        if kind == "judge":
            return fakes.FakeJudge(judge, noise=fake.judge_noise)
        return fakes.FakePoolSource()

    return build


def _real_detector(models: ModelsConfig) -> Adapter:
    from oval.adapters.real.vision import YoloeDetector

    return YoloeDetector(_endpoint(models, "detector"))


def _real_segmentor(models: ModelsConfig) -> Adapter:
    from oval.adapters.real.vision import SamSegmentor

    return SamSegmentor(_endpoint(models, "segmentor"))


def _real_captioner(models: ModelsConfig, retry: RetryConfig) -> Adapter:
    from oval.adapters.real.language import DamCaptioner

    return DamCaptioner(_endpoint(models, "captioner"), retry)


def _real_condenser(models: ModelsConfig, retry: RetryConfig, describe: DescribeConfig) -> Adapter:
    from oval.adapters.real.language import QwenCondenser

    return QwenCondenser(_endpoint(models, "condenser"), retry, describe.max_label_words)


def _real_judge(models: ModelsConfig, retry: RetryConfig, judge: JudgeConfig) -> Adapter:
    from oval.adapters.real.language import QwenJudge

    return QwenJudge(_endpoint(models, "judge"), retry, judge)


def _real_pools(models: ModelsConfig, retry: RetryConfig) -> Adapter:
    from oval.adapters.real.language import QwenPools

    return QwenPools(_endpoint(models, "pools"), retry)


REGISTRY: dict[tuple[str, str], Callable[..., Adapter]] = {
    **{(kind, "fake"): _fake(kind) for kind in KINDS},
    ("detector", "real"): _real_detector,
    ("segmentor", "real"): _real_segmentor,
    ("captioner", "real"): _real_captioner,
    ("condenser", "real"): _real_condenser,
    ("judge", "real"): _real_judge,
    ("pools", "real"): _real_pools,
}
DEFAULT_SLICES: dict[str, Callable[[], Any]] = {
    "judge": JudgeConfig,
    "fake": FakeConfig,
    "retry": RetryConfig,
    "models": ModelsConfig,
    "propose": ProposeConfig,
    "describe": DescribeConfig,
}


def build_adapter(kind: str, backend: str, **slices: Any) -> Adapter:
    """The `backend` adapter of `kind`, given the config slices it reads (missing ones take their defaults)."""
    builder = REGISTRY.get((kind, backend))
    if builder is None:
        raise ValueError(f"unknown adapter {kind!r} for backend {backend!r}; kinds: {', '.join(KINDS)}")
    wanted = inspect.signature(builder).parameters
    unknown = set(slices) - set(DEFAULT_SLICES)
    if unknown:
        raise TypeError(f"unknown config slice(s) {sorted(unknown)}; known: {sorted(DEFAULT_SLICES)}")
    return builder(**{name: slices[name] if name in slices else DEFAULT_SLICES[name]() for name in wanted})


def run_slices(run: RunConfig) -> dict[str, Any]:
    """The slices of a run's config that adapters may read."""
    return {name: getattr(run, name) for name in DEFAULT_SLICES}


def build_adapters(kinds: tuple[str, ...], run: RunConfig) -> dict[str, Adapter]:
    """Instantiate the adapters a stage needs (called once per worker, in the stage's setup)."""
    from oval.adapters.fake.faults import FaultyAdapter

    slices = run_slices(run)
    adapters: dict[str, Adapter] = {}
    for kind in kinds:
        adapter = build_adapter(kind, run.adapters, **slices)
        if kind in run.fake.fault_kinds:
            adapter = FaultyAdapter(adapter, kind, run.fake, run.retry, run.seed)
        adapters[kind] = adapter
    return adapters


__all__ = ["BACKENDS", "KINDS", "REGISTRY", "MissingModel", "build_adapter", "build_adapters", "run_slices"]
