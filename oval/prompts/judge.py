"""What a judge request contains, in one place: the picture, the prompt text and the answer schema for each
`JudgeConfig` switch. The real judge sends exactly this; the fake judge answers in the same schema, so an
ablation switch reaches one function whichever judge runs."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model

from oval.adapters.base import JudgeRequest
from oval.config import JudgeConfig
from oval.prompts import render

# How views are drawn and scaled; part of the real judge's identity, so a change recomputes cached verdicts.
# 2: super-resolution upscales every view, not only views under 448 px.
VIEW_VERSION = 2


def verdict_model(cfg: JudgeConfig) -> type[BaseModel]:
    """The judge's answer schema: the field order is the generation order (reason first, after, or none)."""
    choices = ("accept", "reject", "skip") if cfg.allow_abstain else ("accept", "reject")
    verdict = (Literal[choices], Field(description="Is the annotation correct at the point?"))  # type: ignore[valid-type]
    reason = (str, Field(min_length=1, description="Why, from what is visible at the point."))
    fields = {
        "none": {"verdict": verdict},
        "after": {"verdict": verdict, "reason": reason},
        "first": {"reason": reason, "verdict": verdict},
    }[cfg.reasoning]
    return create_model("JudgeAnswer", __config__=ConfigDict(extra="forbid"), **fields)  # type: ignore[call-overload]


def judge_view(
    image: np.ndarray, req: JudgeRequest | None, cfg: JudgeConfig
) -> tuple[np.ndarray, tuple[int, int] | None]:
    """The picture the judge sees and the point's pixel coordinates in that picture (after any zoom crop
    and upscaling), so the prompt's coordinates and the drawn dot always name the same place."""
    h, w = image.shape[:2]
    view, point = image, None
    if req is not None:
        x, y = req.anchor_px
        x0 = y0 = 0
        if cfg.zoom is not None:  # crop a zoom-sized window around the point
            cw, ch = max(16, int(w * cfg.zoom)), max(16, int(h * cfg.zoom))
            x0, y0 = int(np.clip(x - cw // 2, 0, w - cw)), int(np.clip(y - ch // 2, 0, h - ch))
            view = image[y0 : y0 + ch, x0 : x0 + cw]
        px, py, scale = x - x0, y - y0, 1
        vh, vw = view.shape[:2]
        # Super-resolution is its own switch (the paper's ablation flips it alone, without zoom): the view,
        # whole image or zoom crop, is upscaled 2x whatever its size.
        if cfg.super_resolution:
            view = cv2.resize(view, (vw * 2, vh * 2), interpolation=cv2.INTER_CUBIC)
            scale = 2
        point = (int(px * scale + (scale - 1) / 2), int(py * scale + (scale - 1) / 2))
        if cfg.image == "annotated":
            view = view.copy()
            vw = view.shape[1]
            cv2.circle(view, point, max(4, vw // 120), (255, 0, 0), -1)
            cv2.circle(view, point, max(6, vw // 90), (255, 255, 255), 2)
    return np.ascontiguousarray(view), point


def question(cfg: JudgeConfig) -> str:
    """What the judge is asked to answer, in the order its reasoning switch sets."""
    options = "accept, reject or skip (if you cannot tell)" if cfg.allow_abstain else "accept or reject"
    if cfg.reasoning == "first":
        return f"First explain what is visible at the point, then answer {options}."
    if cfg.reasoning == "after":
        return f"Answer {options}, then explain why."
    return f"Answer {options}."


def grounding(cfg: JudgeConfig, point: tuple[int, int] | None, size: tuple[int, int]) -> str:
    """Where to look: the point's pixel coordinates in the picture (pixel grounding) and the drawn dot."""
    marked = " It is marked with a red dot." if cfg.image == "annotated" else ""
    if cfg.pixel_grounding and point is not None:
        return f"Look at the pixel ({point[0]}, {point[1]}) of this {size[0]}x{size[1]} image.{marked}\n"
    return f"Look at the marked point.{marked}\n" if marked else "Look at the object described below.\n"


def object_prompt(req: JudgeRequest, cfg: JudgeConfig, point: tuple[int, int] | None, size: tuple[int, int]) -> str:
    """The text of a per-object request."""
    return render(
        "judge",
        grounding=grounding(cfg, point, size),
        label=req.label,
        description=req.description,
        question=question(cfg),
    )


def image_view(
    image: np.ndarray, requests: list[JudgeRequest], cfg: JudgeConfig
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The picture of a per-image request and every point's pixel coordinates in it: the whole image (a zoom
    crop has no meaning for many objects at once), upscaled like one object's view, each point drawn with its
    number when the image is annotated. Only the number of calls differs from per-object requests."""
    h, w = image.shape[:2]
    view, scale = image, 1
    if cfg.super_resolution:
        view, scale = cv2.resize(image, (w * 2, h * 2), interpolation=cv2.INTER_CUBIC), 2
    points = [
        (int(r.anchor_px[0] * scale + (scale - 1) / 2), int(r.anchor_px[1] * scale + (scale - 1) / 2))
        for r in requests
    ]
    if cfg.image == "annotated":
        view = view.copy()
        vw = view.shape[1]
        for number, point in enumerate(points, 1):
            cv2.circle(view, point, max(4, vw // 120), (255, 0, 0), -1)
            cv2.circle(view, point, max(6, vw // 90), (255, 255, 255), 2)
            cv2.putText(
                view, str(number), (point[0] + 8, point[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1
            )
    return np.ascontiguousarray(view), points


def image_prompt(
    requests: list[JudgeRequest], cfg: JudgeConfig, points: list[tuple[int, int]], size: tuple[int, int]
) -> str:
    """The text of a per-image request: every annotation numbered; where it is, as the per-object prompt
    would say it (the pixel with pixel grounding, the drawn number when annotated)."""

    def where(i: int, point: tuple[int, int]) -> str:
        if cfg.pixel_grounding:
            return f"the pixel ({point[0]}, {point[1]}) of this {size[0]}x{size[1]} image"
        return f"the point marked {i}" if cfg.image == "annotated" else "an object"

    lines = "\n".join(
        f'{i}. {where(i, point)}: "{r.label}" ({r.description})'
        for i, (r, point) in enumerate(zip(requests, points, strict=True), 1)
    )
    return render("judge_batch", annotations=lines, question=question(cfg))


def image_answer_model(cfg: JudgeConfig, n: int) -> type[BaseModel]:
    """The answer schema of a per-image request: exactly `n` numbered verdicts."""
    answer = verdict_model(cfg)
    item = create_model(
        "Item",
        __config__=ConfigDict(extra="forbid"),
        index=(int, ...),
        **{k: (v.annotation, v) for k, v in answer.model_fields.items()},
    )
    return create_model(
        "Batch", __config__=ConfigDict(extra="forbid"), verdicts=(list[item], Field(min_length=n, max_length=n))
    )


__all__ = [
    "VIEW_VERSION",
    "grounding",
    "image_answer_model",
    "image_prompt",
    "image_view",
    "judge_view",
    "object_prompt",
    "question",
    "verdict_model",
]
