"""Calls to OpenAI-compatible chat servers: the official async client, many requests in flight, retries.

vLLM batches concurrent requests (continuous batching), so a worker keeps up to `max_concurrency` requests
open at once. Each request is retried with the shared policy (`oval/adapters/retry.py`) on timeouts,
connection errors, 429 and 5xx; other HTTP errors are permanent. An answer longer than
`max_response_chars`, or cut off at `max_tokens` (a looping generation), is an error, not a label. The API
key is read from the environment variable the config names and held as a secret; it never enters a
config dump, a fingerprint, an error row or a log line.
"""

from __future__ import annotations

import asyncio
import base64
import concurrent.futures
import io
import json
import os
import random
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from PIL import Image
from pydantic import BaseModel, SecretStr, ValidationError

from oval.adapters.base import ModelError
from oval.adapters.real.png import encode_png
from oval.adapters.retry import (
    UNANSWERED,
    EndpointDown,
    PermanentModelError,
    TransientModelError,
    call_with_retries_async,
)
from oval.config import EndpointConfig, RetryConfig

T = TypeVar("T")


def png_data_url(image: np.ndarray) -> str:
    """A PNG data URL of an RGB(A) uint8 array (lossless: DAM reads the mask from the alpha)."""
    return "data:image/png;base64," + base64.b64encode(encode_png(image)).decode()


def jpeg_data_url(image: np.ndarray, quality: int = 92) -> str:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, "JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def json_schema_format(model: type[BaseModel], name: str) -> dict[str, Any]:
    """vLLM's portable structured-output request: the pydantic model's JSON schema."""
    return {"type": "json_schema", "json_schema": {"name": name, "schema": model.model_json_schema(), "strict": True}}


class ChatClient:
    """One endpoint, one event loop and one HTTP client for the life of the process: `submit` sends a request
    as soon as it is built and returns a future; `run_all` sends a batch and returns one result per request.

    The loop runs in a daemon thread, so requests submitted while the calling thread builds the next ones
    (or from several threads) share one connection pool sized to `max_concurrency`, and the semaphore caps
    what is in flight across all of them. Connections are kept alive between batches and shards: building a
    client and a loop per batch (as `asyncio.run` did) reopened every connection for every shard."""

    def __init__(self, endpoint: EndpointConfig, retry: RetryConfig) -> None:
        self.endpoint, self.retry = endpoint, retry
        key = os.environ.get(endpoint.api_key_env, "") if endpoint.api_key_env else ""
        self._key = SecretStr(key or "EMPTY")  # vLLM and DAM accept any key when they were started without one
        self._started = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pid = os.getpid()
        self._http: Any = None
        self._sem: asyncio.Semaphore | None = None
        self._rng = random.Random(0)  # retry jitter only: it changes when a retry is sent, never an answer
        # Whether the endpoint answers at all, kept by the loop thread alone: requests in a row that got no
        # answer, and while it is taken as down, until when new requests wait before they are sent, and why.
        self._unanswered = 0
        self._down_until: float | None = None
        self._down_why = ""
        self.clients_made = 0  # how many HTTP clients this client has built (tests check it stays 1)

    def identity(self) -> dict[str, Any]:
        return {"base_url": self.endpoint.base_url, "model": self.endpoint.model}

    def _client(self) -> Any:
        import httpx
        from openai import AsyncOpenAI, DefaultAsyncHttpxClient

        limit = self.max_response_bytes

        async def refuse_huge(response: Any) -> None:
            # Checked on the headers, before the body is read: a 50 MB answer is an error, not a memory spike.
            length = response.headers.get("content-length")
            if length is not None and length.isdigit() and int(length) > limit:
                await response.aclose()
                raise PermanentModelError(
                    f"response of {int(length)} bytes exceeds the {limit}-byte cap", kind="too_large"
                )

        # One connection per request in flight, all kept alive: httpx's default keep-alive pool (20) would
        # close and reopen connections above it on every batch.
        n = self.endpoint.max_concurrency
        limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
        self.clients_made += 1
        # Retries are ours (shared policy, counted in errors), so the client's own are off.
        return AsyncOpenAI(
            base_url=self.endpoint.base_url,
            api_key=self._key.get_secret_value(),
            timeout=self.endpoint.timeout_s,
            max_retries=0,
            http_client=DefaultAsyncHttpxClient(event_hooks={"response": [refuse_huge]}, limits=limits),
        )

    def _ensure_loop(self) -> asyncio.AbstractEventLoop:
        with self._started:
            # A forked child has the parent's loop object but not its thread: it starts its own.
            if self._loop is None or self._pid != os.getpid():
                self._pid = os.getpid()
                loop = asyncio.new_event_loop()
                threading.Thread(target=loop.run_forever, name="oval-chat", daemon=True).start()

                async def setup() -> None:
                    self._http, self._sem = self._client(), asyncio.Semaphore(self.endpoint.max_concurrency)

                asyncio.run_coroutine_threadsafe(setup(), loop).result()
                self._loop = loop
            return self._loop

    def close(self) -> None:
        """Close the connections and stop the loop (a worker that ends simply exits; tests call this)."""
        with self._started:
            loop, self._loop = self._loop, None
        if loop is None:
            return
        asyncio.run_coroutine_threadsafe(self._http.close(), loop).result()
        loop.call_soon_threadsafe(loop.stop)

    @property
    def max_response_bytes(self) -> int:
        """The HTTP body cap: the answer cap in UTF-8 worst case, plus the JSON envelope."""
        return self.endpoint.max_response_chars * 4 + 64 * 1024

    async def _one(self, request: dict[str, Any]) -> str | ModelError:
        if self._down_until is not None and (wait := self._down_until - time.monotonic()) > 0:
            # Down: wait for the probe time, then send. A server that is back answers, and the shard goes on; one
            # that is still down fails this request (and so its shard) once its own retries are spent.
            await asyncio.sleep(wait)
        client, sem = self._http, self._sem
        assert sem is not None

        async def attempt(n: int) -> str:
            async with sem:
                response = await client.chat.completions.create(model=self.endpoint.model, **request)
            choice = response.choices[0]
            text = choice.message.content
            if isinstance(text, list):  # DAM streams content as a list of text parts
                text = "".join(part.get("text", "") for part in text if isinstance(part, dict))
            if not isinstance(text, str) or not text.strip():
                raise PermanentModelError("empty answer", kind="parse")
            if len(text) > self.endpoint.max_response_chars:
                raise PermanentModelError(
                    f"answer of {len(text)} characters exceeds max_response_chars={self.endpoint.max_response_chars}",
                    kind="too_long",
                )
            if getattr(choice, "finish_reason", None) == "length":
                raise PermanentModelError(f"answer cut off at max_tokens={self.endpoint.max_tokens}", kind="too_long")
            return text

        result = await call_with_retries_async(attempt, self.retry, self._rng)
        self._answered(result)
        return result

    def _answered(self, result: str | ModelError) -> None:
        """Count a request that got no answer after its retries; raise `EndpointDown` at the `down_after`-th in
        a row. Any answer, an unusable one too (HTTP 400, invalid JSON), shows the endpoint is up."""
        if not isinstance(result, ModelError) or result.kind not in UNANSWERED:
            self._unanswered, self._down_until = 0, None
            return
        self._unanswered += 1
        if self._unanswered >= self.retry.down_after:
            self._down_until = time.monotonic() + self.retry.down_probe_s
            self._down_why = (
                f"{self.endpoint.base_url}: {self._unanswered} requests in a row got no answer (the last: "
                f"{result.message[:200]}); this shard is left for the next run (`oval resume RUN` once the "
                "server answers)"
            )
            raise EndpointDown(self._down_why)

    def submit(self, request: dict[str, Any]) -> concurrent.futures.Future[str | ModelError]:
        """Send one request now (from any thread); its future holds the answer text or why it failed."""
        return asyncio.run_coroutine_threadsafe(self._one(request), self._ensure_loop())

    def run_all(
        self, requests: list[dict[str, Any]], answered: Callable[[int], None] | None = None
    ) -> list[str | ModelError]:
        """Each request's answer text, or why it failed; requests run concurrently up to max_concurrency.
        `answered(i)` is called, in this thread, as request i's result (after its retries) is known."""
        futures = [self.submit(r) for r in requests]
        return gather(futures, answered)

    def ask_json(
        self,
        requests: list[dict[str, Any]],
        model: type[BaseModel],
        name: str,
        answered: Callable[[int], None] | None = None,
    ) -> list[BaseModel | ModelError]:
        """Structured answers validated against `model`, re-asked up to `parse_attempts` times when invalid.
        `answered(i)` is called once per request, when its first answer is back (a re-ask is rare)."""
        fmt = json_schema_format(model, name)
        results: list[BaseModel | ModelError | None] = [None] * len(requests)
        pending = list(range(len(requests)))
        for attempt in range(1, self.endpoint.parse_attempts + 1):
            first = answered if attempt == 1 else None
            answers = self.run_all([{**requests[i], "response_format": fmt} for i in pending], first)
            again = []
            for i, answer in zip(pending, answers, strict=True):
                parsed = self._parse(answer, model, name, attempt)
                if parsed is None:
                    again.append(i)
                else:
                    results[i] = parsed
            pending = again
            if not pending:
                break
        return results  # type: ignore[return-value]

    def submit_json(
        self, request: dict[str, Any], model: type[BaseModel], name: str
    ) -> concurrent.futures.Future[BaseModel | ModelError]:
        """One structured request sent now (from any thread), re-asked as `ask_json` re-asks it; its future
        holds the validated answer or why there is none."""
        fmt = json_schema_format(model, name)

        async def asked() -> BaseModel | ModelError:
            attempt = 1
            while (
                parsed := self._parse(await self._one({**request, "response_format": fmt}), model, name, attempt)
            ) is None:
                attempt += 1  # _parse gives None only while attempts are left
            return parsed

        return asyncio.run_coroutine_threadsafe(asked(), self._ensure_loop())

    def _parse(
        self, answer: str | ModelError, model: type[BaseModel], name: str, attempt: int
    ) -> BaseModel | ModelError | None:
        """The answer validated against `model`, its error, or None to ask again (invalid, attempts left)."""
        if isinstance(answer, ModelError):
            return answer
        try:
            return model.model_validate(json.loads(answer))
        except (json.JSONDecodeError, ValidationError) as exc:
            if attempt < self.endpoint.parse_attempts:
                return None
            return ModelError("parse", f"invalid {name} answer after {attempt} asks: {str(exc)[:200]}", attempt)


def gather(futures: list[concurrent.futures.Future[T]], answered: Callable[[int], None] | None = None) -> list[T]:
    """The futures' results in their order, calling `answered(i)` in this thread as future i completes."""
    if answered is not None:
        index = {id(f): i for i, f in enumerate(futures)}
        for future in concurrent.futures.as_completed(futures):
            answered(index[id(future)])
    return [f.result() for f in futures]


def user_message(text: str, image_url: str | None = None) -> list[dict[str, Any]]:
    """One user turn; the image first, so vLLM's prefix cache shares it across the questions about it."""
    content: list[dict[str, Any]] = []
    if image_url is not None:
        content.append({"type": "image_url", "image_url": {"url": image_url}})
    content.append({"type": "text", "text": text})
    return [{"role": "user", "content": content}]


__all__ = [
    "ChatClient",
    "gather",
    "TransientModelError",
    "jpeg_data_url",
    "json_schema_format",
    "png_data_url",
    "user_message",
]
