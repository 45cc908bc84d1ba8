"""The adapter Protocols: batch calls are part of the contract, with a default that loops."""

import numpy as np

from oval.adapters.base import Captioner, Judge, JudgeRequest, Verdict


class _OneAtATime(Captioner, Judge):
    def __init__(self) -> None:
        self.calls: list[int] = []

    def identity(self) -> dict:
        return {"kind": "test"}

    def describe(self, image, masks):
        self.calls.append(len(masks))
        return [f"region of {int(m.sum())} px" for m in masks]

    def judge(self, image, requests):
        self.calls.append(len(requests))
        return [Verdict(verdict="accept", reason=f"{r.label} is at the point") for r in requests]


def test_batch_calls_default_to_one_call_per_image():
    adapter = _OneAtATime()
    image = np.zeros((4, 4, 3), np.uint8)
    masks = [np.eye(4, dtype=bool), np.ones((4, 4), bool)]
    assert adapter.describe_many([(image, masks), (image, masks[:1])]) == [
        ["region of 4 px", "region of 16 px"],
        ["region of 4 px"],
    ]
    request = JudgeRequest(object_id="o1", anchor_px=(1, 1), anchor=(250, 250), label="chair", description="A chair.")
    (verdicts,) = adapter.judge_many([(image, [request])])
    assert verdicts[0].reason == "chair is at the point"
    assert adapter.calls == [2, 1, 1]
