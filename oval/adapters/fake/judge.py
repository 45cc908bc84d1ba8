"""A fake VLM judge: checks a label against the pixels at its anchor.

It grows the region under the anchor, names its colour and guesses its category from its look, then accepts
the label if both agree. The JudgeConfig switches change what it looks at, so judge variants differ in a
deterministic way (e.g. a plain image without pixel grounding misreads the point more often).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oval.adapters.base import Judge, JudgeRequest, ModelError, Verdict
from oval.adapters.fake.vision import category_scores, colour_name, features, grow_box, known_category
from oval.config import JudgeConfig
from oval.ids import unit_float
from oval.prompts.judge import verdict_model

MIN_AREA_FRACTION = 0.0012  # below this the region is clutter too small to name


class FakeJudge(Judge):
    def __init__(self, config: JudgeConfig, noise: float = 0.06, tolerance: int = 14) -> None:
        self.config = config
        self.noise = noise
        self.tolerance = tolerance

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "fake-judge",
            "version": 1,
            "noise": self.noise,
            "tolerance": self.tolerance,
            "config": self.config.model_dump(),
        }

    def _look(self, image: np.ndarray, req: JudgeRequest) -> tuple[bool, str, bool]:
        """(label fits, reason, ambiguous)."""
        cfg = self.config
        h, w = image.shape[:2]
        x, y = req.anchor_px
        if not cfg.pixel_grounding:  # without coordinates the judge localises the point less precisely
            x = int(np.clip(x + (unit_float(req.object_id, "gx") - 0.5) * 0.06 * w, 0, w - 1))
            y = int(np.clip(y + (unit_float(req.object_id, "gy") - 0.5) * 0.06 * h, 0, h - 1))
        region = grow_box(image, x, y, self.tolerance)
        f = features(image, region)
        patch = image[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3].reshape(-1, 3)
        colour = colour_name(np.median(patch, axis=0))
        ranked = category_scores(f)
        top = [name for _, name in ranked[: 1 if cfg.image == "plain" else 2]]
        if cfg.zoom is not None:  # a crop hides the context: any plausible category passes
            top = [name for _, name in ranked[:3]]
        category = known_category(req.label)
        small_limit = MIN_AREA_FRACTION * (0.5 if cfg.super_resolution else 1.0)
        ambiguous = len(ranked) > 1 and ranked[0][0] - ranked[1][0] < 0.5
        if f.area_fraction < small_limit and category not in ("wall", "floor"):
            return False, f"the region at the point is tiny clutter, too small to be a {req.label}", ambiguous
        if category is None:
            return False, f"'{req.label}' does not name a recognisable object", ambiguous
        if not req.label.startswith(colour):
            return False, f"the point lies on a {colour} surface, not a {req.label}", ambiguous
        if category not in top:
            return False, f"the {colour} region at the point looks like a {ranked[0][1]}, not a {category}", ambiguous
        return True, f"the point lies on a {colour} region shaped like a {category}", ambiguous

    def _judge_one(self, image: np.ndarray, req: JudgeRequest) -> Verdict | ModelError:
        cfg = self.config
        fits, reason, ambiguous = self._look(image, req)
        noise = (
            self.noise * (0.6 if cfg.reasoning == "first" else 1.0) * (1.5 if cfg.query_mode == "per_image" else 1.0)
        )
        votes = [fits != (unit_float(req.object_id, "noise", k) < noise) for k in range(cfg.votes)]
        accept = sum(votes) * 2 > len(votes)
        if cfg.allow_abstain and ambiguous:
            return self._answer("skip", f"unsure: {reason}")
        if accept != fits:
            reason = "the label looks plausible at the point" if accept else f"doubtful: {reason}"
        return self._answer("accept" if accept else "reject", reason)

    def _answer(self, verdict: str, reason: str) -> Verdict:
        """The answer in the schema the real judge's server must fill for this config (oval/prompts/judge.py),
        then as a Verdict the way the real judge turns one: no reason field means 'accepted' / 'rejected'."""
        answer = verdict_model(self.config).model_validate(
            {"verdict": verdict} if self.config.reasoning == "none" else {"verdict": verdict, "reason": reason}
        )
        text = getattr(answer, "reason", None) or ("accepted" if verdict == "accept" else "rejected")
        return Verdict(verdict=answer.verdict, reason=text)  # type: ignore[attr-defined]

    def judge(self, image: np.ndarray, requests: list[JudgeRequest]) -> list[Verdict | ModelError]:
        writable = image if image.flags.writeable else image.copy()  # one copy per image, not per object
        return [self._judge_one(writable, r) for r in requests]
