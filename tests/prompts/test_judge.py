"""The judge request contract: each JudgeConfig switch changes the part of the request it names."""

import numpy as np
import pytest

from oval.adapters.base import JudgeRequest
from oval.config import JudgeConfig
from oval.prompts.judge import judge_view, object_prompt, verdict_model

IMAGE = np.full((240, 320, 3), 120, np.uint8)  # a small picture: super-resolution applies
REQ = JudgeRequest(
    object_id="o1", anchor_px=(160, 120), anchor=(500, 500), label="red chair", description="A red chair."
)
BASE = JudgeConfig(query_mode="per_object", image="annotated", reasoning="after", pixel_grounding=False, dedup=False)


def _request(cfg: JudgeConfig) -> tuple[np.ndarray, str, list[str], tuple]:
    view, point = judge_view(IMAGE, REQ, cfg)
    schema = verdict_model(cfg).model_json_schema()
    return (
        view,
        object_prompt(REQ, cfg, point, (view.shape[1], view.shape[0])),
        list(schema["properties"]),
        (tuple(schema["properties"]["verdict"]["enum"])),
    )


@pytest.mark.parametrize(
    ("switch", "changes"),
    [
        ({"pixel_grounding": True}, {"text"}),
        ({"image": "plain"}, {"image", "text"}),  # no dot, and the prompt no longer mentions one
        ({"super_resolution": True}, {"image"}),  # 320x240 is small: upscaled, with or without zoom
        ({"zoom": 0.5}, {"image"}),
        ({"reasoning": "first"}, {"text", "schema"}),
        ({"reasoning": "none"}, {"text", "schema"}),
        ({"allow_abstain": True}, {"text", "choices"}),
    ],
)
def test_each_switch_changes_only_its_part(switch, changes):
    base = _request(BASE)
    flipped = _request(BASE.model_copy(update=switch))
    differs = {
        "image": base[0].shape != flipped[0].shape or not np.array_equal(base[0], flipped[0]),
        "text": base[1] != flipped[1],
        "schema": base[2] != flipped[2],
        "choices": base[3] != flipped[3],
    }
    assert {part for part, d in differs.items() if d} == changes


def test_pixel_grounding_names_the_pixel_of_the_picture_sent():
    cfg = BASE.model_copy(update={"pixel_grounding": True, "zoom": 0.5, "super_resolution": True})
    view, point = judge_view(IMAGE, REQ, cfg)
    assert view.shape[:2] == (240, 320)  # a 160x120 crop around the point, upscaled 2x
    assert point == (160, 120)  # the crop's centre, x2
    assert "Look at the pixel (160, 120) of this 320x240 image." in object_prompt(REQ, cfg, point, (320, 240))
    assert (view[120, 160] == (255, 0, 0)).all()  # the dot is drawn where the text points


def test_a_per_image_request_changes_only_how_many_calls_there_are():
    """`batch` (one call per image) keeps base's picture and base's way of naming the point: the dots are
    drawn when the image is annotated, and coordinates appear only with pixel grounding."""
    from oval.prompts.judge import image_prompt, image_view

    requests = [REQ, REQ.model_copy(update={"object_id": "o2", "anchor_px": (40, 200), "label": "lamp"})]
    batch = BASE.model_copy(update={"query_mode": "per_image"})
    view, points = image_view(IMAGE, requests, batch)
    assert points == [(160, 120), (40, 200)] and (view[120, 160] == (255, 0, 0)).all()
    text = image_prompt(requests, batch, points, (320, 240))
    assert '1. the point marked 1: "red chair"' in text and "pixel" not in text
    grounded = batch.model_copy(update={"pixel_grounding": True})
    text = image_prompt(requests, grounded, points, (320, 240))
    assert '2. the pixel (40, 200) of this 320x240 image: "lamp"' in text
    plain, _ = image_view(IMAGE, requests, batch.model_copy(update={"image": "plain"}))
    assert np.array_equal(plain, IMAGE)
