"""Adapters by (kind, backend), each built from only the config slices it reads."""

import pytest

from oval.adapters import build_adapter
from oval.adapters.registry import KINDS, REGISTRY, MissingModel
from oval.config import EndpointConfig, JudgeConfig, ModelsConfig


def test_every_kind_has_a_fake_and_a_real_builder():
    assert set(REGISTRY) == {(k, b) for k in KINDS for b in ("fake", "real")}


def test_a_judge_is_built_from_its_judge_config_alone():
    judge = JudgeConfig(reasoning="none", votes=3)
    fake = build_adapter("judge", "fake", judge=judge)
    assert fake.identity()["config"] == judge.model_dump()
    models = ModelsConfig(judge=EndpointConfig(base_url="http://127.0.0.1:9/v1", model="qwen3-vl"))
    real = build_adapter("judge", "real", judge=judge, models=models)
    assert real.identity()["base_url"] == "http://127.0.0.1:9/v1" and real.identity()["config"]["votes"] == 3


def test_bad_requests_are_named():
    with pytest.raises(MissingModel, match=r"adapters: real needs models.detector"):
        build_adapter("detector", "real")
    with pytest.raises(ValueError, match="unknown adapter 'camera' for backend 'fake'"):
        build_adapter("camera", "fake")
    with pytest.raises(TypeError, match=r"unknown config slice\(s\) \['jduge'\]"):
        build_adapter("judge", "fake", jduge=JudgeConfig())
