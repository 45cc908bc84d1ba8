"""Adapter contracts: one Protocol per model kind. Stages see only these, never HTTP or ONNX.

Every call is batched, and every per-item result may instead be a `ModelError` (the item failed after the
adapter's own retries); stages record those in the errors table and go on with the rest of the batch.
`identity()` names the model (name, file hash or endpoint) and enters the stage fingerprint. The driver
builds adapters only to ask their identity, so constructors must be cheap: load weights or open sessions
lazily, on first use inside the worker.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from oval.masks import MaskLike


@dataclass(frozen=True)
class ModelError:
    """A per-item model failure, stored as data rather than raised."""

    kind: str  # 'model' (call failed), 'parse' (answer did not validate), 'timeout', ...
    message: str
    attempts: int = 1


@dataclass(frozen=True)
class Detection:
    mask: MaskLike  # bool HxW in the upright image, or a BoxMask of one (the fake detector's: no whole frames)
    score: float
    label: str | None
    box: tuple[float, float, float, float] | None = None  # x1 y1 x2 y2 in image pixels, when the model gives one


@dataclass(frozen=True)
class Mask:
    mask: np.ndarray  # bool HxW
    score: float  # predicted quality in [0, 1]


class Condensed(BaseModel):
    """The condenser's structured answer; its JSON schema constrains the real LLM's decoding."""

    model_config = ConfigDict(extra="forbid")
    label: str = Field(description="A short noun phrase naming the object, e.g. 'red chair'.", min_length=1)
    description: str = Field(description="One short sentence describing the object.", min_length=1)


class JudgeRequest(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    object_id: str
    anchor_px: tuple[int, int]
    anchor: tuple[int, int]
    label: str
    description: str


class Verdict(BaseModel):
    """The judge's structured answer."""

    model_config = ConfigDict(extra="forbid")
    verdict: Literal["accept", "reject", "skip"] = Field(description="Whether the annotation is correct.")
    reason: str = Field(description="Why, grounded in what is visible at the point.", min_length=1)


class Pools(BaseModel):
    model_config = ConfigDict(extra="forbid")
    hard_negatives: list[str] = Field(description="Visually similar labels with different semantics.")
    synonyms: list[str] = Field(description="Alternative valid labels for the same object.")


@runtime_checkable
class Adapter(Protocol):
    def identity(self) -> dict[str, Any]: ...


@runtime_checkable
class ReportsRuntime(Protocol):
    """An adapter that can say how it actually ran (e.g. the ONNX Runtime provider in use, which can differ
    from the one asked for). Recorded per shard in the marker's stats, never in a fingerprint: the same model
    on a GPU or a CPU is the same model."""

    def runtime(self) -> dict[str, str]: ...


class Detector(Adapter, Protocol):
    def detect(self, images: list[np.ndarray]) -> list[list[Detection] | ModelError]: ...


class Segmentor(Adapter, Protocol):
    def prepare(self, image: np.ndarray) -> Any:
        """Per-image work done once (SAM's image embedding), reused by every `segment` call."""

    def segment(self, prepared: Any, points: list[tuple[int, int]]) -> list[Mask | ModelError]: ...


class Captioner(Adapter, Protocol):
    def describe(self, image: np.ndarray, masks: list[MaskLike]) -> list[str | ModelError]: ...

    def describe_many(
        self,
        items: list[tuple[np.ndarray, list[MaskLike]]],
        done: Callable[[int], None] | None = None,
        each: Callable[[int, str | ModelError], None] | None = None,
    ) -> list[list[str | ModelError]]:
        """Every (image, masks) of a shard in one call, calling `done(n)` as n more masks are answered and
        `each(k, answer)` with each answer (k counts masks across `items`). The default asks one image at a
        time; a server-backed captioner overrides it to keep many requests in flight."""
        out, k = [], 0
        for image, masks in items:
            answers = self.describe(image, masks)
            out.append(answers)
            if done is not None:
                done(len(masks))
            for answer in answers:
                if each is not None:
                    each(k, answer)
                k += 1
        return out


class Condenser(Adapter, Protocol):
    def condense(self, texts: list[str]) -> list[Condensed | ModelError]: ...


class Judge(Adapter, Protocol):
    def judge(self, image: np.ndarray, requests: list[JudgeRequest]) -> list[Verdict | ModelError]: ...

    def judge_many(
        self, work: list[tuple[np.ndarray, list[JudgeRequest]]], done: Callable[[int], None] | None = None
    ) -> list[list[Verdict | ModelError]]:
        """Every (image, requests) of a shard in one call, calling `done(n)` as n more requests are answered;
        the default judges one image at a time."""
        out = []
        for image, requests in work:
            out.append(self.judge(image, requests))
            if done is not None:
                done(len(requests))
        return out


class PoolSource(Adapter, Protocol):
    def pools(self, labels: list[str]) -> list[Pools | ModelError]: ...
