"""The language-model adapters: DescribeAnything (captions), Qwen3 (condense, pools), Qwen3-VL (judge)."""

from __future__ import annotations

import concurrent.futures
import queue
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import BaseModel

from oval.adapters.base import Captioner, Condensed, Judge, JudgeRequest, ModelError, Pools, Verdict
from oval.adapters.real.chat import ChatClient, jpeg_data_url, user_message
from oval.adapters.real.dam_view import RequestImages
from oval.adapters.retry import UNANSWERED
from oval.config import EndpointConfig, JudgeConfig, RetryConfig
from oval.masks import MaskLike
from oval.prompts import prompt_hash, render
from oval.prompts.judge import (
    VIEW_VERSION,
    image_answer_model,
    image_prompt,
    image_view,
    judge_view,
    object_prompt,
    verdict_model,
)

NO_THINKING = {"chat_template_kwargs": {"enable_thinking": False}}  # Qwen3 hybrid models: answer directly


class DamCaptioner(Captioner):
    """DAM's dam_server.py: the image with the mask in its alpha channel, one image per request."""

    def __init__(self, endpoint: EndpointConfig, retry: RetryConfig) -> None:
        self.client = ChatClient(endpoint, retry)
        self.endpoint = endpoint
        # A plain endpoint (no view_size field) sends full resolution, as before the field existed.
        self.view_size: int | None = getattr(endpoint, "view_size", None)
        self.view_steps: int | None = getattr(endpoint, "view_steps", None)
        self.encode_threads: int = getattr(endpoint, "encode_threads", 1)

    def identity(self) -> dict[str, Any]:
        identity = {"kind": "dam", **self.client.identity(), "prompt": prompt_hash("describe")}
        if self.view_size is not None:  # absent at full resolution, so such runs keep their fingerprints
            identity["view_size"] = self.view_size
            if self.view_steps is not None:  # no downscale, no rounding of it
                identity["view_steps"] = self.view_steps
        return identity

    def describe(self, image: np.ndarray, masks: list[MaskLike]) -> list[str | ModelError]:
        return self.describe_many([(image, masks)])[0]

    def describe_many(
        self,
        items: list[tuple[np.ndarray, list[MaskLike]]],
        done: Callable[[int], None] | None = None,
        each: Callable[[int, str | ModelError], None] | None = None,
    ) -> list[list[str | ModelError]]:
        """All masks of many images as one stream: each request is sent as soon as its image is encoded
        (on `encode_threads` threads), so the server has work while the rest of the shard is encoded, and
        each answer is handed to `each(k, answer)` (k counts masks across `items`) in this thread as it
        returns, while later requests are still being encoded and sent. At most twice `max_concurrency`
        encoded requests are held at once, which bounds a worker's memory (a 1296x968 request is up to
        3.7 MB) however large the shard, with the shared encodings of the frames being encoded (about 9 MB
        a 1296x968 frame, `RequestImages`)."""
        text = "\n" + render("describe")  # the server inserts the <image> token itself
        # (an image's request images, which mask): the masks of one image share the image's encoding
        pairs = [
            (images, k)
            for images in (RequestImages(i, m, self.view_size, self.view_steps) for i, m in items)
            for k in range(len(images.masks))
        ]
        held = threading.BoundedSemaphore(2 * self.endpoint.max_concurrency)
        # (k, the answer's future) as each answer is known, or (k, the exception) if its request was never sent
        finished: queue.SimpleQueue[tuple[int, Any]] = queue.SimpleQueue()

        stop = threading.Event()  # set when the stream fails: the requests not yet encoded are not built

        def send(k: int, pair: tuple[RequestImages, int]) -> None:
            if stop.is_set():
                return
            held.acquire()
            try:
                request = {
                    "messages": user_message(text, pair[0].url(pair[1])),
                    "max_tokens": self.endpoint.max_tokens,
                    "temperature": self.endpoint.temperature,
                }
                answer = self.client.submit(request)
            except BaseException as exc:
                held.release()
                finished.put((k, exc))
                return

            def back(future: concurrent.futures.Future[str | ModelError]) -> None:
                held.release()
                finished.put((k, future))

            answer.add_done_callback(back)

        flat: list[str | ModelError] = [None] * len(pairs)  # type: ignore[list-item]
        with concurrent.futures.ThreadPoolExecutor(self.encode_threads, thread_name_prefix="oval-encode") as pool:
            for k, pair in enumerate(pairs):
                pool.submit(send, k, pair)
            try:
                for _ in pairs:
                    k, outcome = finished.get()
                    if isinstance(outcome, BaseException):
                        raise outcome
                    flat[k] = outcome.result()
                    if done is not None:
                        done(1)
                    if each is not None:
                        each(k, flat[k])
            except BaseException:
                stop.set()  # e.g. EndpointDown: the shard fails as a whole, so the rest is not worth encoding
                raise
        out, k = [], 0
        for _, masks in items:
            out.append(flat[k : k + len(masks)])
            k += len(masks)
        return out


class QwenCondenser:
    def __init__(self, endpoint: EndpointConfig, retry: RetryConfig, max_words: int) -> None:
        self.client, self.endpoint, self.max_words = ChatClient(endpoint, retry), endpoint, max_words

    def identity(self) -> dict[str, Any]:
        return {"kind": "qwen-condense", **self.client.identity(), "prompt": prompt_hash("condense")}

    def _request(self, text: str) -> dict[str, Any]:
        return {
            "messages": user_message(render("condense", caption=text, max_words=self.max_words)),
            "max_tokens": self.endpoint.max_tokens,
            "temperature": self.endpoint.temperature,
            "extra_body": NO_THINKING,
        }

    def condense(self, texts: list[str]) -> list[Condensed | ModelError]:
        requests = [self._request(t) for t in texts]
        return self.client.ask_json(requests, Condensed, "condensed")  # type: ignore[return-value]

    def submit(self, text: str) -> concurrent.futures.Future[Condensed | ModelError]:
        """Condense one caption now (from any thread), as `condense` would: describe sends each caption
        here as it returns, so the condenser works while the captioner still has the shard's requests."""
        return self.client.submit_json(self._request(text), Condensed, "condensed")  # type: ignore[return-value]


class QwenPools:
    """Synonyms and hard negatives per label, asked once per label per worker."""

    def __init__(self, endpoint: EndpointConfig, retry: RetryConfig) -> None:
        self.client, self.endpoint = ChatClient(endpoint, retry), endpoint
        self.cache: dict[str, Pools | ModelError] = {}

    def identity(self) -> dict[str, Any]:
        return {"kind": "qwen-pools", **self.client.identity(), "prompt": prompt_hash("pools")}

    def pools(self, labels: list[str]) -> list[Pools | ModelError]:
        todo = sorted({label for label in labels if label not in self.cache})
        requests = [
            {
                "messages": user_message(render("pools", label=label)),
                "max_tokens": self.endpoint.max_tokens,
                "temperature": self.endpoint.temperature,
                "extra_body": NO_THINKING,
            }
            for label in todo
        ]
        answers = dict(zip(todo, self.client.ask_json(requests, Pools, "pools"), strict=True))
        for label, answer in answers.items():
            # An answer, or an error the server gave, stands for the worker's life; one that got no answer at
            # all (an outage) is asked again for the next shard that has the label.
            if not (isinstance(answer, ModelError) and answer.kind in UNANSWERED):
                self.cache[label] = answer  # type: ignore[assignment]
        return [self.cache[label] if label in self.cache else answers[label] for label in labels]


class QwenJudge(Judge):
    """Qwen3-VL as the quality gate; every JudgeConfig switch changes the request, as in the paper's ablation."""

    def __init__(self, endpoint: EndpointConfig, retry: RetryConfig, config: JudgeConfig) -> None:
        self.client, self.endpoint, self.config = ChatClient(endpoint, retry), endpoint, config
        self.answer = verdict_model(config)

    def identity(self) -> dict[str, Any]:
        name = "judge_batch" if self.config.query_mode == "per_image" else "judge"
        return {
            "kind": "qwen-judge",
            **self.client.identity(),
            "prompt": prompt_hash(name),
            "views": VIEW_VERSION,
            "config": self.config.model_dump(),
        }

    def _request(self, image: np.ndarray | str, text: str, temperature: float) -> dict[str, Any]:
        return {
            "messages": user_message(text, image if isinstance(image, str) else jpeg_data_url(image)),
            "max_tokens": self.endpoint.max_tokens,
            "temperature": temperature,
        }

    def _to_verdict(self, answers: list[BaseModel | ModelError]) -> Verdict | ModelError:
        good = [a for a in answers if not isinstance(a, ModelError)]
        if not good:
            return answers[0]  # type: ignore[return-value]
        votes = Counter(a.verdict for a in good)  # type: ignore[attr-defined]
        winner = sorted(votes, key=lambda v: (-votes[v], v != "reject"))[0]  # ties go to reject: the safe side
        first = next(a for a in good if a.verdict == winner)  # type: ignore[attr-defined]
        reason = getattr(first, "reason", None) or ("accepted" if winner == "accept" else "rejected")
        return Verdict(verdict=winner, reason=reason)

    def judge(self, image: np.ndarray, requests: list[JudgeRequest]) -> list[Verdict | ModelError]:
        return self.judge_many([(image, requests)])[0]

    def judge_many(
        self, work: list[tuple[np.ndarray, list[JudgeRequest]]], done: Callable[[int], None] | None = None
    ) -> list[list[Verdict | ModelError]]:
        """Verdicts for many images' objects, all their calls in one concurrent batch; `done(1)` as each
        object's votes are all back."""
        cfg = self.config
        temperature = max(self.endpoint.temperature, 0.7) if cfg.votes > 1 else self.endpoint.temperature
        if cfg.query_mode == "per_image":
            verdicts = []
            for image, requests in work:
                verdicts.append(self._judge_image(image, requests, temperature))
                if done is not None:
                    done(len(requests))
            return verdicts
        calls, owners = [], []
        # One JPEG per distinct picture: a plain, unzoomed view is the image itself for every object of it,
        # and votes repeat their request. The views stay referenced, so an id is never reused meanwhile.
        encoded: dict[int, tuple[np.ndarray, str]] = {}
        for w, (image, requests) in enumerate(work):
            for i, req in enumerate(requests):
                view, point = judge_view(image, req, cfg)
                if id(view) not in encoded:
                    encoded[id(view)] = (view, jpeg_data_url(view))
                url = encoded[id(view)][1]
                text = object_prompt(req, cfg, point, (view.shape[1], view.shape[0]))
                for _ in range(cfg.votes):
                    calls.append(self._request(url, text, temperature))
                    owners.append((w, i))
        waiting = Counter(owners)  # votes still out per object

        def answered(call: int) -> None:
            waiting[owners[call]] -= 1
            if waiting[owners[call]] == 0 and done is not None:
                done(1)

        answers = self.client.ask_json(calls, self.answer, "verdict", answered)
        grouped: list[list[list[BaseModel | ModelError]]] = [[[] for _ in requests] for _, requests in work]
        for (w, i), a in zip(owners, answers, strict=True):
            grouped[w][i].append(a)
        return [[self._to_verdict(g) for g in image_groups] for image_groups in grouped]

    def _judge_image(
        self, image: np.ndarray, requests: list[JudgeRequest], temperature: float
    ) -> list[Verdict | ModelError]:
        if not requests:
            return []
        batch = image_answer_model(self.config, len(requests))
        view, points = image_view(image, requests, self.config)
        text = image_prompt(requests, self.config, points, (view.shape[1], view.shape[0]))
        votes = self.client.ask_json([self._request(view, text, temperature)] * self.config.votes, batch, "verdicts")
        per_object: list[list[BaseModel | ModelError]] = [[] for _ in requests]
        for answer in votes:
            if isinstance(answer, ModelError):
                for g in per_object:
                    g.append(answer)
                continue
            by_index = {v.index: v for v in answer.verdicts}  # type: ignore[attr-defined]
            for i, g in enumerate(per_object, 1):
                g.append(by_index.get(i, ModelError("parse", f"no verdict for annotation {i}")))
        return [self._to_verdict(g) for g in per_object]


__all__ = ["DamCaptioner", "QwenCondenser", "QwenJudge", "QwenPools"]
