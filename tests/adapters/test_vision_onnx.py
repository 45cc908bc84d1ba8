"""YOLOE and SAM adapters on tiny ONNX graphs whose right decoding is known."""

import numpy as np
import pytest

from oval.adapters.base import Mask, ModelError
from oval.adapters.real.vision import SamSegmentor, YoloeDetector, letterbox, masks_to_image
from oval.config import DetectorModelConfig, SegmentorModelConfig

from .tiny_onnx import sam_decoder, sam_encoder, yoloe_end2end_layout, yoloe_nms_layout


def test_letterbox_matches_ultralytics_geometry():
    padded, r, (left, top) = letterbox(np.zeros((96, 128, 3), np.uint8), 64)
    assert padded.shape == (64, 64, 3) and r == 0.5 and (left, top) == (0, 8)
    assert (padded[:8] == 114).all() and (padded[8:56] == 0).all()


def _whole_frame_masks(logits: np.ndarray, boxes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """ultralytics' `process_mask_native` for a frame whose letterbox has no padding: each mask resized to the
    whole frame, thresholded at 0, and every pixel whose centre lies outside its box cleared."""
    import cv2

    h, w = shape
    out = np.zeros((len(logits), h, w), bool)
    for mask, logit, (x1, y1, x2, y2) in zip(out, logits, boxes, strict=True):
        mask[:] = cv2.resize(logit, (w, h), interpolation=cv2.INTER_LINEAR) > 0
        c0, c1, r0, r1 = (max(0, int(np.ceil(v))) for v in (x1, x2, y1, y2))
        mask[:r0], mask[r1:], mask[:, :c0], mask[:, c1:] = False, False, False, False
    return out


def test_masks_come_back_as_their_boxes_with_the_whole_frame_pixels():
    rng = np.random.default_rng(0)
    h, w = 480, 640  # 4:3 prototypes of a 4:3 frame: no padding to cut
    logits = rng.normal(size=(5, 120, 160)).astype(np.float32)
    logits[3] = -1.0  # a mask with no pixel: an empty box
    boxes = np.array(
        [[0, 0, 640, 480], [10.5, 20.2, 200.9, 300.0], [600, 400, 640, 480], [5, 5, 50, 50], [9, 9, 9, 40]]
    )
    masks = masks_to_image(logits, boxes, (h, w))
    for mask, expected in zip(masks, _whole_frame_masks(logits, boxes, (h, w)), strict=True):
        assert mask.shape == (h, w) and mask.tight() is mask and np.array_equal(mask.full(), expected)
    assert masks[3].crop.size == 0 and masks[4].crop.size == 0  # no pixels; a box of no width


@pytest.mark.parametrize("model", [yoloe_nms_layout, yoloe_end2end_layout])
def test_yoloe_box_comes_back_at_its_place_in_the_original_image(tmp_path, model):
    path = tmp_path / "yoloe.onnx"
    path.write_bytes(model())
    detector = YoloeDetector(DetectorModelConfig(path=str(path), providers=["CPUExecutionProvider"]))
    (detections,) = detector.detect([np.zeros((96, 128, 3), np.uint8)])
    # The duplicate is suppressed, the lamp is under conf; the chair at (24..40, 16..32) of the 64 px
    # letterboxed frame (scale 0.5, 8 px padding on top) is x 48..80, y 16..48 of the 128x96 image.
    assert len(detections) == 1
    d = detections[0]
    assert d.label == "chair" and d.score == pytest.approx(0.9)
    x, y, w, h = d.mask.box
    assert abs(x - 48) <= 2 and abs(y - 16) <= 2 and abs(w - 32) <= 3 and abs(h - 32) <= 3
    assert detector.identity()["sha256"]


def test_sam_decodes_points_with_the_cached_embedding(tmp_path):
    (tmp_path / "enc.onnx").write_bytes(sam_encoder())
    (tmp_path / "dec.onnx").write_bytes(sam_decoder(48, 64))
    sam = SamSegmentor(
        SegmentorModelConfig(
            encoder=str(tmp_path / "enc.onnx"), decoder=str(tmp_path / "dec.onnx"), providers=["CPUExecutionProvider"]
        )
    )
    prepared = sam.prepare(np.zeros((48, 64, 3), np.uint8))
    assert prepared["embedding"].shape == (1, 256, 64, 64) and prepared["input_size"] == (768, 1024)
    masks = sam.segment(prepared, [(5, 5), (40, 20)])
    assert all(isinstance(m, Mask) and m.score == pytest.approx(0.9) for m in masks)
    # Upscaled from low_res_masks: the left half of the low-resolution content is the left half of the image.
    assert masks[0].mask[:, :32].all() and not masks[0].mask[:, 32:].any()


def test_sam_decoder_answer_of_the_wrong_shape_is_a_parse_error(tmp_path):
    (tmp_path / "enc.onnx").write_bytes(sam_encoder())
    (tmp_path / "dec.onnx").write_bytes(sam_decoder(48, 64, low_res=64))
    sam = SamSegmentor(
        SegmentorModelConfig(
            encoder=str(tmp_path / "enc.onnx"), decoder=str(tmp_path / "dec.onnx"), providers=["CPUExecutionProvider"]
        )
    )
    (wrong,) = sam.segment(sam.prepare(np.zeros((48, 64, 3), np.uint8)), [(1, 1)])
    assert isinstance(wrong, ModelError) and wrong.kind == "parse" and "low_res_masks" in wrong.message


def test_the_dense_loop_runs_on_sam_and_stops_when_prompts_give_nothing_new(tmp_path):
    from oval.stages import ProposeStage
    from tests.stages.helpers import batch, run_config

    (tmp_path / "enc.onnx").write_bytes(sam_encoder())
    (tmp_path / "dec.onnx").write_bytes(sam_decoder(48, 64))
    run = run_config(
        proposer="dense",
        adapters="real",
        models={
            "segmentor": {
                "encoder": str(tmp_path / "enc.onnx"),
                "decoder": str(tmp_path / "dec.onnx"),
                "providers": ["CPUExecutionProvider"],
            }
        },
    )
    stage = ProposeStage(run)
    from oval.adapters import build_adapters

    stage.setup(build_adapters(stage.adapter_kinds, run))
    result = stage.process(batch([np.zeros((48, 64, 3), np.uint8)]))
    # The decoder always answers the left half: accepted once, then every later prompt overlaps it.
    assert len(result.rows) == 1 and result.rows[0]["bbox_w"] == 32 and result.errors == []
