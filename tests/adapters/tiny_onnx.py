"""Tiny ONNX graphs with the real models' input and output names, whose outputs are known constants."""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def constant_model(
    inputs: list[tuple[str, list]], outputs: list[tuple[str, np.ndarray]], metadata: dict | None = None
) -> bytes:
    """A graph whose outputs are the given arrays (through Identity), with the given inputs declared."""
    vi = lambda n, s: helper.make_tensor_value_info(n, TensorProto.FLOAT, s)  # noqa: E731
    inits, nodes = [], []
    for i, (name, value) in enumerate(outputs):
        inits.append(numpy_helper.from_array(value.astype(np.float32), f"c{i}"))
        nodes.append(helper.make_node("Identity", [f"c{i}"], [name]))
    graph = helper.make_graph(
        nodes, "tiny", [vi(*x) for x in inputs], [vi(n, list(v.shape)) for n, v in outputs], inits
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    for key, value in (metadata or {}).items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    onnx.checker.check_model(model)
    return model.SerializeToString()


NAMES = "{0: 'chair', 1: 'lamp'}"
SIZE, NM, PROTO = 64, 4, 16


def _protos() -> np.ndarray:
    protos = np.full((1, NM, PROTO, PROTO), -1.0, np.float32)
    protos[0, 0] = 1.0  # prototype 0 is positive everywhere: the mask is the box
    return protos


def yoloe_nms_layout() -> bytes:
    """[1, 4+nc+32, N]: one chair box at (24..40, 16..32) of the 64 px letterboxed frame, a weaker duplicate
    NMS must drop, and a lamp below the confidence threshold."""
    nc = 2
    pred = np.zeros((4 + nc + NM, 3), np.float32)
    pred[:, 0] = [32, 24, 16, 16, 0.9, 0.0, 1, 0, 0, 0]
    pred[:, 1] = [33, 25, 16, 16, 0.6, 0.0, 1, 0, 0, 0]
    pred[:, 2] = [10, 10, 6, 6, 0.0, 0.1, 1, 0, 0, 0]
    return constant_model(
        [("images", [1, 3, SIZE, SIZE])], [("output0", pred[None]), ("output1", _protos())], {"names": NAMES}
    )


def yoloe_end2end_layout() -> bytes:
    """[1, 300, 6+32]: the same chair as x1 y1 x2 y2 score class, already past NMS."""
    pred = np.zeros((1, 300, 6 + NM), np.float32)
    pred[0, 0] = [24, 16, 40, 32, 0.9, 0, 1, 0, 0, 0]
    return constant_model(
        [("images", [1, 3, SIZE, SIZE])], [("output0", pred), ("output1", _protos())], {"names": NAMES}
    )


def sam_encoder() -> bytes:
    return constant_model([("images", [1, 3, 1024, 1024])], [("image_embeddings", np.zeros((1, 256, 64, 64)))])


def sam_decoder(height: int, width: int, low_res: int = 256) -> bytes:
    """Answers one mask, the left half of an image of the given size, with predicted IoU 0.9: strong logits in
    the left half of the low-resolution grid's content (SAM's 256x256 view of the padded 1024 input)."""
    scale = 1024 / max(height, width)
    content_w = int(width * scale + 0.5) * low_res // 1024
    low = np.full((1, 1, low_res, low_res), -20.0, np.float32)
    low[0, 0, :, : content_w // 2] = 20.0
    masks = np.where(np.arange(width) < width // 2, 20.0, -20.0) * np.ones((1, 1, height, 1), np.float32)
    inputs = [
        ("image_embeddings", [1, 256, 64, 64]),
        ("point_coords", [1, "num_points", 2]),
        ("point_labels", [1, "num_points"]),
        ("mask_input", [1, 1, 256, 256]),
        ("has_mask_input", [1]),
        ("orig_im_size", [2]),
    ]
    return constant_model(inputs, [("masks", masks), ("iou_predictions", np.array([[0.9]])), ("low_res_masks", low)])
