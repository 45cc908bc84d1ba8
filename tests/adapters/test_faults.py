import numpy as np

from oval.adapters.base import JudgeRequest, ModelError, Verdict
from oval.adapters.fake import FakeJudge
from oval.adapters.fake.faults import FaultyAdapter
from oval.config import FakeConfig, JudgeConfig, RetryConfig

FAST = RetryConfig(max_attempts=4, initial_backoff_s=0.0)


def _requests(n: int) -> list[JudgeRequest]:
    return [
        JudgeRequest(object_id=f"o{i}", anchor_px=(10 + i, 10), anchor=(20, 20), label="red chair", description="x")
        for i in range(n)
    ]


def _image() -> np.ndarray:
    return np.full((48, 64, 3), 200, np.uint8)


def test_transient_faults_are_absorbed_by_retries_with_identical_answers():
    inner = FakeJudge(JudgeConfig())
    faults = FakeConfig(fault_kinds=["judge"], transient_failure_rate=1.0, transient_failures=3)
    flaky = FaultyAdapter(inner, "judge", faults, FAST, seed=0)
    requests = _requests(5)
    assert flaky.judge(_image(), requests) == inner.judge(_image(), requests)
    assert flaky.calls == 5 * 4  # three failures and one success per item
    assert flaky.identity() == inner.identity()  # a flaky server is not a different model


def test_too_many_transient_failures_and_permanent_faults_become_model_errors():
    inner = FakeJudge(JudgeConfig())
    exhausted = FaultyAdapter(
        inner, "judge", FakeConfig(transient_failure_rate=1.0, transient_failures=4), FAST, seed=0
    )
    (result,) = exhausted.judge(_image(), _requests(1))
    assert isinstance(result, ModelError) and (result.kind, result.attempts) == ("unavailable", 4)

    permanent = FaultyAdapter(inner, "judge", FakeConfig(permanent_failure_rate=0.5), FAST, seed=0)
    results = permanent.judge(_image(), _requests(40))
    failed = [r for r in results if isinstance(r, ModelError)]
    assert 8 <= len(failed) <= 32 and all(r.kind == "model" and r.attempts == 1 for r in failed)
    assert all(isinstance(r, Verdict) for r in results if r not in failed)
    # Which items fail is a function of the item, so a rerun fails exactly the same ones.
    again = FaultyAdapter(inner, "judge", FakeConfig(permanent_failure_rate=0.5), FAST, seed=0)
    assert again.judge(_image(), _requests(40)) == results
