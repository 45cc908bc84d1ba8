"""The real adapters: YOLOE and SAM on ONNX Runtime, DAM, Qwen3 and Qwen3-VL over OpenAI-compatible servers."""

from __future__ import annotations

from oval.adapters.base import Adapter
from oval.config import RunConfig


class MissingModel(ValueError):
    """`adapters: real` without the model a stage needs."""


def build_real(kind: str, run: RunConfig) -> Adapter:
    from oval.adapters.real.language import DamCaptioner, QwenCondenser, QwenJudge, QwenPools
    from oval.adapters.real.vision import SamSegmentor, YoloeDetector

    models = run.models
    role = "condenser" if kind == "pools" and models.pools is None else kind
    cfg = getattr(models, role)
    if cfg is None:
        raise MissingModel(f"adapters: real needs models.{kind} in the models config (see `oval check-models`)")
    if kind == "detector":
        return YoloeDetector(cfg)
    if kind == "segmentor":
        return SamSegmentor(cfg)
    if kind == "captioner":
        return DamCaptioner(cfg, run.retry)
    if kind == "condenser":
        return QwenCondenser(cfg, run.retry, run.describe.max_label_words)
    if kind == "judge":
        return QwenJudge(cfg, run.retry, run.judge)
    if kind == "pools":
        return QwenPools(cfg, run.retry)
    raise ValueError(f"unknown adapter kind {kind!r}")


__all__ = ["MissingModel", "build_real"]
