"""OVAL's YOLOE and SAM decoding equal the reference implementations, on real architectures.

The models are ultralytics' YOLOE-11n-seg and segment-anything's Sam (reduced encoder) with random weights
(tests/reference_models.py), exported by OVAL's own export code. The references are ultralytics' segment
predictor (`retina_masks=True`, masks at the original size) and `SamPredictor`, run on the same torch
models. The export has a fixed square input, so ultralytics is given the same square letterbox
(`rect=False`); OVAL's images are RGB and ultralytics takes BGR, so it gets the channels reversed.
"""

from __future__ import annotations

import numpy as np
import pytest

from oval.adapters.base import Mask
from oval.adapters.real.vision import SamSegmentor, YoloeDetector, stability_score
from oval.config import DetectorModelConfig, SegmentorModelConfig
from oval.masks import BoxMask
from tests.reference_models import (
    CONF,
    IOU,
    NAMES,
    SHAPES,
    explained,
    mask_iou,
    match_detections,
    scene,
    ultralytics_detections,
)

pytestmark = pytest.mark.reference
CPU = ["CPUExecutionProvider"]


@pytest.fixture(scope="module")
def yoloe_on_onnx(reference_exports):
    """ultralytics' own predictor running the exported graph (its AutoBackend on ONNX Runtime)."""
    from oval.export._ultralytics import ultralytics

    _, path = reference_exports["yoloe"]
    return ultralytics().YOLO(str(path), task="segment")


@pytest.mark.parametrize("agnostic", [True, False], ids=["agnostic-nms", "per-class-nms"])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[1]}x{s[0]}")
def test_yoloe_detections_equal_ultralytics_on_the_exported_graph(reference_exports, yoloe_on_onnx, shape, agnostic):
    """Decoding alone: the same raw outputs, so exactly the same detections, scores and boxes."""
    _, path = reference_exports["yoloe"]
    cfg = DetectorModelConfig(path=str(path), providers=CPU, conf=CONF, iou=IOU, agnostic_nms=agnostic)
    total = 0
    for seed in range(2):
        image = scene(shape, seed)
        reference = ultralytics_detections(yoloe_on_onnx, image, agnostic)
        (ours,) = YoloeDetector(cfg).detect([image])
        pairs, missing, extra = match_detections(reference, ours)
        assert missing == [] and extra == [] and len(ours) == len(reference)
        for ref, det in pairs:
            assert np.abs(np.array(det.box) - ref["box"]).max() <= 1e-3
            assert det.score == pytest.approx(ref["score"], abs=1e-6)
            assert isinstance(det.mask, BoxMask) and det.mask.tight() is det.mask  # its box, never a whole frame
            assert mask_iou(det.mask.full(), ref["mask"]) >= 0.995
            assert det.mask.shape == shape
        total += len(pairs)
    assert total >= 3, "the random-weight model must give detections, or the comparison proves nothing"


@pytest.mark.parametrize("agnostic", [True, False], ids=["agnostic-nms", "per-class-nms"])
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[1]}x{s[0]}")
def test_yoloe_detections_equal_ultralytics_on_the_torch_model(reference_exports, shape, agnostic):
    """Export and decoding together, against the PyTorch model the checkpoint holds."""
    model, path = reference_exports["yoloe"]
    cfg = DetectorModelConfig(path=str(path), providers=CPU, conf=CONF, iou=IOU, agnostic_nms=agnostic)
    total = 0
    for seed in range(2):
        image = scene(shape, seed)
        reference = ultralytics_detections(model, image, agnostic)
        (ours,) = YoloeDetector(cfg).detect([image])
        pairs, missing, extra = match_detections(reference, ours)
        # PyTorch and ONNX Runtime differ by ~1e-5 in scores and ~0.002 px in boxes, and the two orders of
        # summation change with the thread count. A detection one side lacks must sit at a threshold (score at
        # conf, IoU at the NMS threshold), except for chains: NMS drops a box A because it overlaps B, so when
        # B flips at the threshold, A flips far from it. One such flip in a hundred is allowed; the exact
        # comparison of the decoding is the test above, on identical raw outputs.
        unexplained = [r["score"] for r in missing if not explained(r, reference, CONF, IOU, agnostic)]
        unexplained += [d.score for d in extra if not explained(d, ours, CONF, IOU, agnostic)]
        assert len(unexplained) <= len(reference) // 100, (len(reference), len(ours), unexplained)
        for ref, det in pairs:
            assert np.abs(np.array(det.box) - ref["box"]).max() <= 1.0
            assert det.score == pytest.approx(ref["score"], abs=1e-4)
            assert mask_iou(det.mask.full(), ref["mask"]) >= 0.98
        total += len(pairs)
    assert total >= 3, "the random-weight model must give detections, or the comparison proves nothing"


def test_yoloe_export_equals_the_torch_model(reference_exports):
    """The exported graph computes what the torch model computes, on a letterboxed ScanNet frame."""
    import onnxruntime as ort
    import torch

    from oval.adapters.real.vision import letterbox

    model, path = reference_exports["yoloe"]
    boxed, _, _ = letterbox(scene((968, 1296), 0), 640)
    x = (boxed.astype(np.float32) / 255).transpose(2, 0, 1)[None]
    out0, protos = ort.InferenceSession(str(path), providers=CPU).run(None, {"images": x})
    ultralytics_detections(model, scene((480, 640), 0))  # the predictor's own (fused) network, set up
    with torch.no_grad():
        out = model.predictor.model(torch.from_numpy(x))
    # A segmentation model answers (predictions, prototypes), possibly nested one level for the export head.
    pred, ref_protos = out[0] if isinstance(out[0], (list, tuple)) else out[:2]
    pred, ref_protos = pred.numpy(), ref_protos.numpy()
    assert np.abs(pred[:, :4] - out0[:, :4]).max() < 0.05  # boxes, letterboxed px
    assert np.abs(pred[:, 4 : 4 + len(NAMES)] - out0[:, 4 : 4 + len(NAMES)]).max() < 1e-4  # class scores
    assert np.abs(ref_protos - protos).max() < 1e-3


def test_yoloe_export_carries_its_vocabulary_and_settings(reference_exports):
    import onnxruntime as ort

    from oval.export.onnx_meta import read_metadata

    _, path = reference_exports["yoloe"]
    meta = ort.InferenceSession(str(path), providers=CPU).get_modelmeta().custom_metadata_map
    detector = YoloeDetector(DetectorModelConfig(path=str(path), providers=CPU))
    detector._load()
    assert detector.names == NAMES and detector.size == 640
    record = read_metadata(meta)
    assert record["classes"] == len(NAMES) and record["imgsz"] == 640 and record["model"] == "yoloe"


@pytest.fixture(scope="module")
def sam_pair(reference_exports):
    from segment_anything import SamPredictor

    sam, encoder, decoder = reference_exports["sam"]
    cfg = SegmentorModelConfig(encoder=str(encoder), decoder=str(decoder), providers=CPU)
    return SamPredictor(sam), SamSegmentor(cfg)


def _points(shape: tuple[int, int]) -> list[tuple[int, int]]:
    h, w = shape
    return [(w // 3, h // 2), (2, 3), (w - 3, h - 2), (w // 2, h // 5)]


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[1]}x{s[0]}")
def test_sam_masks_equal_sam_predictor(sam_pair, shape):
    predictor, ours = sam_pair
    image = scene(shape, 7)
    predictor.set_image(image, image_format="RGB")
    prepared = ours.prepare(image)
    assert np.abs(prepared["embedding"] - predictor.features.numpy()).max() < 1e-3
    for point in _points(shape):
        masks, scores, _ = predictor.predict(
            point_coords=np.array([point]), point_labels=np.array([1]), multimask_output=True, return_logits=True
        )
        best = int(np.argmax(scores))
        decoded = ours.decode(prepared, point)
        assert decoded.token == best + 1, "the same multimask output (tokens 1-3) is chosen"
        assert decoded.iou == pytest.approx(float(scores[best]), abs=1e-3)
        assert decoded.logits.shape == shape
        assert mask_iou(decoded.logits > 0, masks[best] > predictor.model.mask_threshold) >= 0.99
        assert np.abs(decoded.logits - masks[best]).max() < 1e-2


def test_sam_stability_equals_segment_anything(sam_pair):
    import torch
    from segment_anything.utils.amg import calculate_stability_score

    predictor, ours = sam_pair
    image = scene((480, 640), 3)
    prepared = ours.prepare(image)
    logits = np.stack([ours.decode(prepared, p).logits for p in _points((480, 640))])
    # The random decoder's logits are soft (|logit| mostly < 1); scaled copies cover stable masks too.
    logits = np.concatenate([logits, logits * 10, logits * 1000])
    expected = calculate_stability_score(torch.from_numpy(logits), 0.0, 1.0).numpy()
    np.testing.assert_allclose(stability_score(logits), expected, rtol=1e-6)
    assert expected.min() < 0.5 and expected.max() > 0.95


def test_sam_segment_scores_unstable_masks_zero(sam_pair, reference_exports):
    _, ours = sam_pair
    _, encoder, decoder = reference_exports["sam"]
    image = scene((480, 640), 3)
    prepared = ours.prepare(image)
    decoded = ours.decode(prepared, (100, 100))
    assert float(stability_score(decoded.logits)) < 0.95  # the random decoder's soft mask
    (unstable,) = ours.segment(prepared, [(100, 100)])
    assert isinstance(unstable, Mask) and unstable.score == 0.0 and (unstable.mask == (decoded.logits > 0)).all()
    lenient = SamSegmentor(
        SegmentorModelConfig(encoder=str(encoder), decoder=str(decoder), providers=CPU, stability_thresh=0.0)
    )
    (kept,) = lenient.segment(lenient.prepare(image), [(100, 100)])
    assert kept.score == pytest.approx(decoded.iou) and kept.score > 0
