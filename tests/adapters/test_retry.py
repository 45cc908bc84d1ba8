import random

import pytest

from oval.adapters.base import ModelError
from oval.adapters.retry import (
    PermanentModelError,
    TransientModelError,
    backoff_seconds,
    call_with_retries,
    is_transient,
)
from oval.config import RetryConfig

POLICY = RetryConfig(max_attempts=4, initial_backoff_s=1.0, max_backoff_s=3.0, multiplier=2.0, jitter=0.0)


def _flaky(failures: int, exc: Exception):
    calls = []

    def fn(attempt: int) -> str:
        calls.append(attempt)
        if attempt <= failures:
            raise exc
        return "ok"

    return fn, calls


def test_transient_failures_are_retried_with_capped_exponential_backoff():
    fn, calls = _flaky(3, TransientModelError("503"))
    waits: list[float] = []
    assert call_with_retries(fn, POLICY, sleep=waits.append) == "ok"
    assert calls == [1, 2, 3, 4]
    assert waits == [1.0, 2.0, 3.0]  # 1, 2, then 4 capped at 3


def test_giving_up_returns_a_model_error_with_the_attempt_count():
    fn, calls = _flaky(10, TimeoutError("read timed out"))
    result = call_with_retries(fn, POLICY, sleep=lambda s: None)
    assert isinstance(result, ModelError)
    assert (result.kind, result.attempts) == ("timeout", 4) and "read timed out" in result.message
    assert calls == [1, 2, 3, 4]


def test_permanent_errors_are_not_retried_and_bugs_are_not_swallowed():
    fn, calls = _flaky(10, PermanentModelError("HTTP 400: image too large", kind="model"))
    assert call_with_retries(fn, POLICY, sleep=lambda s: None) == ModelError("model", "HTTP 400: image too large", 1)
    assert calls == [1]
    fn, calls = _flaky(10, KeyError("bug"))
    with pytest.raises(KeyError):
        call_with_retries(fn, POLICY, sleep=lambda s: None)
    assert calls == [1]


class _HTTPError(Exception):
    def __init__(self, status_code: int) -> None:
        super().__init__(f"HTTP {status_code}")
        self.status_code = status_code


@pytest.mark.parametrize(("status", "transient"), [(429, True), (500, True), (503, True), (400, False), (404, False)])
def test_http_status_decides_what_is_transient(status, transient):
    assert is_transient(_HTTPError(status)) is transient


def test_jitter_only_shortens_the_wait():
    policy = RetryConfig(initial_backoff_s=2.0, jitter=0.5)
    rng = random.Random(0)
    waits = [backoff_seconds(policy, 1, rng) for _ in range(200)]
    assert all(1.0 <= w <= 2.0 for w in waits) and max(waits) - min(waits) > 0.5


def test_the_sync_and_async_loops_apply_one_rule():
    import asyncio

    from oval.adapters.retry import call_with_retries, call_with_retries_async
    from oval.config import RetryConfig

    class HTTPError(Exception):
        def __init__(self, status: int) -> None:
            super().__init__(f"server answered {status}")
            self.status_code = status

    policy = RetryConfig(max_attempts=3, initial_backoff_s=0.0)

    def script(*statuses: int):
        def fn(attempt: int) -> str:
            if attempt <= len(statuses):
                raise HTTPError(statuses[attempt - 1])
            return f"ok on attempt {attempt}"

        return fn

    async def run_async(fn):
        async def coro(attempt: int) -> str:
            return fn(attempt)

        return await call_with_retries_async(coro, policy)

    for statuses, expected in [
        ((503, 429), "ok on attempt 3"),
        ((400,), ModelError("model", "HTTP 400: server answered 400", 1)),
        ((404,), ModelError("endpoint", "HTTP 404: server answered 404", 1)),  # the same for every request
        ((503, 503, 503), ModelError("unavailable", "gave up after 3 attempts: server answered 503", 3)),
    ]:
        sync = call_with_retries(script(*statuses), policy, sleep=lambda s: None)
        assert sync == expected == asyncio.run(run_async(script(*statuses)))
