import numpy as np

from oval.imaging import ImageDecodeError
from oval.masks import decode_rle
from oval.stages import ProposeStage
from tests.stages.helpers import batch, make_stage


def test_dense_finds_clearly_more_objects_than_sparse(demo_images):
    sparse = make_stage(ProposeStage, proposer="sparse").process(batch(demo_images))
    dense = make_stage(ProposeStage, proposer="dense").process(batch(demo_images))
    n_sparse, n_dense = len(sparse.rows), len(dense.rows)
    assert n_sparse >= 3 * len(demo_images)
    assert n_dense >= 2 * n_sparse


def test_dense_respects_the_budget_and_masks_do_not_overlap(demo_images):
    result = make_stage(ProposeStage, proposer="dense", propose={"dense_budget": 5}).process(batch(demo_images[:2]))
    per_image = {}
    for row in result.rows:
        per_image.setdefault(row["image_id"], []).append(decode_rle(row["mask_rle"], row["height"], row["width"]))
    assert all(len(masks) <= 5 for masks in per_image.values())
    for masks in per_image.values():
        assert np.stack(masks).sum(axis=0).max() == 1  # each pixel in at most one accepted proposal


def test_sparse_proposals_of_a_known_blob():
    image = np.full((240, 320, 3), (128, 128, 128), np.uint8)
    image[40:120, 60:200] = (200, 40, 40)  # one red rectangle on grey
    (row,) = make_stage(ProposeStage).process(batch([image])).rows
    assert (row["bbox_x"], row["bbox_y"], row["bbox_w"], row["bbox_h"]) == (60, 40, 140, 80)
    assert row["area"] == 140 * 80 and row["rank"] == 0


def test_object_ids_are_stable_and_distinct(demo_images):
    a = make_stage(ProposeStage).process(batch(demo_images[:2])).rows
    b = make_stage(ProposeStage).process(batch(demo_images[:2])).rows
    assert [r["object_id"] for r in a] == [r["object_id"] for r in b]
    assert len({r["object_id"] for r in a}) == len(a)


def test_an_undecodable_image_is_an_error_row_and_the_rest_is_labeled(demo_images):
    b = batch(demo_images[:2])
    bad_id = b.frames[0]["image_id"]
    b.images[bad_id] = ImageDecodeError("corrupt", "img0.png: image file is truncated")
    result = make_stage(ProposeStage).process(b)
    assert [e["record_id"] for e in result.errors] == [bad_id]
    assert result.errors[0]["error_kind"] == "corrupt" and "img0.png" in result.errors[0]["message"]
    assert result.rows and all(r["image_id"] == b.frames[1]["image_id"] for r in result.rows)


class _FirstPromptFails:
    """A segmentor whose very first answer is unusable (score 0), then behaves like the fake."""

    def __init__(self) -> None:
        from oval.adapters.fake import FakeSegmentor

        self.inner, self.calls = FakeSegmentor(), 0

    def identity(self) -> dict:
        return {"kind": "first-fails"}

    def prepare(self, image):
        return self.inner.prepare(image)

    def segment(self, prepared, points):
        from oval.adapters.base import Mask

        masks = self.inner.segment(prepared, points)
        self.calls += 1
        return [Mask(mask=masks[0].mask, score=0.0), *masks[1:]] if self.calls == 1 else masks


def test_a_failed_prompt_does_not_end_the_dense_loop(demo_images):
    from oval.config import ProposeConfig
    from oval.stages.propose import dense_proposals

    masks = dense_proposals(demo_images[0], _FirstPromptFails(), ProposeConfig())
    assert len(masks) >= 10
    assert np.stack([m.mask for m in masks]).any(axis=0).mean() > 0.8  # most of the image ends up covered


class _BrokenDetector:
    """Answers that do not fit the image: a mask of the wrong size, then a score out of range."""

    def __init__(self, answer):
        self.answer = answer

    def identity(self):
        return {"kind": "broken"}

    def detect(self, images):
        return [self.answer for _ in images]


def test_detections_that_do_not_fit_the_image_are_errors_not_labels(demo_images):
    from oval.adapters.base import Detection

    image = demo_images[0]
    h, w = image.shape[:2]
    for answer, why in (
        ([Detection(mask=np.ones((h // 2, w), bool), score=0.9, label=None)], "mask for a"),
        ([Detection(mask=np.ones((h, w), bool), score=1.7, label=None)], "outside [0, 1]"),
    ):
        stage = make_stage(ProposeStage)
        stage.setup({"detector": _BrokenDetector(answer)})
        result = stage.process(batch([image]))
        assert result.rows == [] and len(result.errors) == 1
        assert result.errors[0]["error_kind"] == "parse" and why in result.errors[0]["message"]
