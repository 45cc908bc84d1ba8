"""Fault injection around any adapter: a flaky server, a bad request, a worker that dies mid-shard.

Which items fail is a pure function of (seed, adapter kind, item content), so a test knows exactly what a
run must survive. Every item goes through `call_with_retries`, the same policy real adapters use, so the
tests exercise the production retry path rather than a test double of it.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from oval.adapters.base import Adapter, Captioner, Condensed, Judge, ModelError
from oval.adapters.retry import PermanentModelError, TransientModelError, call_with_retries
from oval.config import FakeConfig, RetryConfig
from oval.ids import unit_float
from oval.masks import MaskLike, full_mask

R = TypeVar("R")


def _digest(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return hashlib.blake2b(np.ascontiguousarray(value).tobytes(), digest_size=8).hexdigest()
    return hashlib.blake2b(repr(value).encode(), digest_size=8).hexdigest()


class FaultyAdapter(Captioner, Judge):
    """Wraps one adapter; calls it one item at a time so each item fails or succeeds on its own."""

    def __init__(self, inner: Adapter, kind: str, faults: FakeConfig, retry: RetryConfig, seed: int) -> None:
        self.inner, self.kind, self.faults, self.retry, self.seed = inner, kind, faults, retry, seed
        self.calls = 0  # attempts made, for tests that count retries
        self.answers: dict[str, int] = {}  # answers given per item, so only the first can be malformed

    def identity(self) -> dict[str, Any]:
        return self.inner.identity()  # faults model the server's health, not the model

    def _maybe_crash(self) -> None:
        path = self.faults.crash_file
        if path is None:
            return
        try:
            with open(path, "x") as f:  # exclusive create: exactly one worker dies, once
                f.write(f"{self.kind} worker {os.getpid()} killed by fault injection\n")
        except FileExistsError:
            return
        os._exit(17)

    def _malformed(self, key: str) -> bool:
        """Whether this answer for `key` is to be malformed: the first one, for the chosen share of items."""
        self.answers[key] = self.answers.get(key, 0) + 1
        chosen = unit_float(self.seed, "malformed", self.kind, key) < self.faults.malformed_output_rate
        return chosen and self.answers[key] == 1

    def _call(self, key: str, one: Callable[[], R]) -> R | ModelError:
        def attempt(n: int) -> R:
            self.calls += 1
            self._maybe_crash()
            if unit_float(self.seed, "permanent", self.kind, key) < self.faults.permanent_failure_rate:
                raise PermanentModelError(f"injected: the {self.kind} server rejected this request (HTTP 400)")
            transient = unit_float(self.seed, "transient", self.kind, key) < self.faults.transient_failure_rate
            if transient and n <= self.faults.transient_failures:
                raise TransientModelError(f"injected: the {self.kind} server answered HTTP 503 (attempt {n})")
            return one()

        return call_with_retries(attempt, self.retry)

    # One method per adapter protocol; each item is keyed by its content.
    def detect(self, images: list[np.ndarray]) -> list[Any]:
        return [self._call(_digest(im), lambda im=im: self.inner.detect([im])[0]) for im in images]

    def prepare(self, image: np.ndarray) -> tuple[str, Any]:
        return _digest(image), self.inner.prepare(image)

    def segment(self, prepared: tuple[str, Any], points: list[tuple[int, int]]) -> list[Any]:
        key, inner = prepared
        return [self._call(f"{key}:{p}", lambda p=p: self.inner.segment(inner, [p])[0]) for p in points]

    def describe(self, image: np.ndarray, masks: list[MaskLike]) -> list[Any]:
        out = []
        for m in masks:
            key = _digest(full_mask(m))  # the whole frame's bytes, whichever form the mask came in
            answer = self._call(key, lambda m=m: self.inner.describe(image, [m])[0])
            out.append("" if self._malformed(key) and isinstance(answer, str) else answer)
        return out

    def condense(self, texts: list[str]) -> list[Any]:
        out = []
        for t in texts:
            key = _digest(t)
            answer = self._call(key, lambda t=t: self.inner.condense([t])[0])
            if self._malformed(key) and isinstance(answer, Condensed):  # a generation stuck in a loop
                answer = Condensed(label="chair chair chair chair", description="a chair " * 12)
            out.append(answer)
        return out

    def judge(self, image: np.ndarray, requests: list[Any]) -> list[Any]:
        return [self._call(r.object_id, lambda r=r: self.inner.judge(image, [r])[0]) for r in requests]

    def pools(self, labels: list[str]) -> list[Any]:
        return [self._call(_digest(label), lambda label=label: self.inner.pools([label])[0]) for label in labels]


__all__ = ["FaultyAdapter"]
