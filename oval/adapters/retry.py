"""Retries with capped exponential backoff for transient model failures.

Adapters raise `TransientModelError` (or let a known transient exception through, see `is_transient`) for
failures worth another try: timeouts, refused connections, HTTP 429 and 5xx. Anything else is permanent and
is not retried. After the last attempt the item becomes a `ModelError` carrying the attempt count, which the
stage stores in the errors table; nothing is raised past the adapter.
"""

from __future__ import annotations

import asyncio
import random
import time
from collections.abc import Awaitable, Callable
from typing import TypeVar

from oval.adapters.base import ModelError
from oval.config import RetryConfig

T = TypeVar("T")

TRANSIENT_HTTP_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})


class TransientModelError(Exception):
    """A failure that may succeed when tried again (the server was busy, slow or briefly unreachable)."""

    def __init__(self, message: str, kind: str = "unavailable") -> None:
        super().__init__(message)
        self.kind = kind


class PermanentModelError(Exception):
    """A failure that will not go away by retrying (bad request, unparseable answer after re-asking)."""

    def __init__(self, message: str, kind: str = "model") -> None:
        super().__init__(message)
        self.kind = kind


class EndpointDown(Exception):
    """An endpoint left `RetryConfig.down_after` requests in a row unanswered. Raised out of the adapter, so the
    shard fails as a whole (a failure record) and the next run computes it again: an outage must not turn
    every record of the run into a recorded failure. Later requests wait `down_probe_s` before they are sent,
    so a server that is restarted costs the shards in flight, not the rest of the run."""


UNANSWERED = frozenset({"unavailable", "timeout"})  # the kinds of a request that got no answer at all
# Statuses an endpoint gives every request while it is set up wrong (a base_url without /v1, a model name it
# does not serve, a missing API key): kind "endpoint", which says nothing of the record.
MISCONFIGURED_HTTP_STATUS = frozenset({401, 403, 404})
NOT_SERVED = UNANSWERED | {"endpoint"}  # kinds of a request its endpoint did not serve


def is_transient(exc: BaseException) -> bool:
    """Transient by type: our own marker, timeouts and connection errors, or an HTTP status worth retrying."""
    if isinstance(exc, TransientModelError | TimeoutError | ConnectionError):
        return True
    status = http_status(exc)
    if status is not None:
        return status in TRANSIENT_HTTP_STATUS
    # The openai client's timeout and connection errors carry no status; match them by name to avoid importing it.
    return type(exc).__name__ in {"APITimeoutError", "APIConnectionError", "ReadTimeout", "ConnectTimeout"}


def backoff_seconds(policy: RetryConfig, attempt: int, rng: random.Random) -> float:
    """Wait before attempt `attempt + 1` (attempt counts from 1): exponential, capped, with jitter taken off."""
    wait = min(policy.max_backoff_s, policy.initial_backoff_s * policy.multiplier ** (attempt - 1))
    return wait * (1.0 - policy.jitter * rng.random())


def http_status(exc: BaseException) -> int | None:
    status = getattr(exc, "status_code", None)
    if status is None:
        status = getattr(getattr(exc, "response", None), "status_code", None)
    return status if isinstance(status, int) else None


def settle(exc: Exception, attempt: int, policy: RetryConfig) -> ModelError | None:
    """The one rule for a failed attempt: None to try again (after `backoff_seconds`), or the `ModelError` the
    item ends as. Permanent errors and HTTP errors the server will repeat (400, 404, 413, ...) end at once;
    transient ones end after `policy.max_attempts`; anything else is a bug and is raised."""
    if isinstance(exc, PermanentModelError):
        return ModelError(exc.kind, str(exc), attempt)
    if not is_transient(exc):
        status = http_status(exc)
        if status is not None:
            kind = "endpoint" if status in MISCONFIGURED_HTTP_STATUS else "model"
            return ModelError(kind, f"HTTP {status}: {str(exc)[:300]}", attempt)
        raise exc
    if attempt < policy.max_attempts:
        return None
    timeout = "timeout" in type(exc).__name__.lower()
    kind = getattr(exc, "kind", None) or ("timeout" if timeout else "unavailable")
    return ModelError(kind, f"gave up after {attempt} attempts: {str(exc)[:300]}", attempt)


def call_with_retries(
    fn: Callable[[int], T],
    policy: RetryConfig,
    sleep: Callable[[float], None] = time.sleep,
    rng: random.Random | None = None,
) -> T | ModelError:
    """Call `fn(attempt)` until it returns or `settle` ends the item."""
    rng = rng or random.Random()
    for attempt in range(1, policy.max_attempts + 1):
        try:
            return fn(attempt)
        except Exception as exc:
            ended = settle(exc, attempt, policy)
            if ended is not None:
                return ended
            sleep(backoff_seconds(policy, attempt, rng))
    raise AssertionError("unreachable")  # settle ends the item at the last attempt


async def call_with_retries_async(
    fn: Callable[[int], Awaitable[T]], policy: RetryConfig, rng: random.Random | None = None
) -> T | ModelError:
    """`call_with_retries` for a coroutine: the same rule, waiting with `asyncio.sleep`."""
    rng = rng or random.Random()
    for attempt in range(1, policy.max_attempts + 1):
        try:
            return await fn(attempt)
        except Exception as exc:
            ended = settle(exc, attempt, policy)
            if ended is not None:
                return ended
            await asyncio.sleep(backoff_seconds(policy, attempt, rng))
    raise AssertionError("unreachable")


__all__ = [
    "MISCONFIGURED_HTTP_STATUS",
    "NOT_SERVED",
    "UNANSWERED",
    "EndpointDown",
    "PermanentModelError",
    "TransientModelError",
    "backoff_seconds",
    "call_with_retries",
    "call_with_retries_async",
    "is_transient",
    "settle",
]
