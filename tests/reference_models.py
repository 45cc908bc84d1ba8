"""Real model architectures with random weights, built from their own code: YOLOE from ultralytics' YAML and
SAM from segment-anything's modules, seeded, small enough for a CPU.

Random weights give no detections and tiny activations, so two things make the answers worth comparing:
batch-norm statistics are re-estimated on synthetic scenes (activations of real scale everywhere), and the
classification head's bias and temperature are set so that a few dozen anchors clear the confidence
threshold with scores spread over (0.25, 1), instead of none, or all at 1.0 where ties make NMS arbitrary.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import cv2
import numpy as np

NAMES = ["chair", "table", "lamp", "person", "sofa", "plant"]
CONF, IOU = 0.25, 0.7
# ScanNet's frames, VGA, a portrait phone photo and a small odd size: every letterbox and pad case.
SHAPES = [(968, 1296), (480, 640), (1200, 700), (333, 500)]


def need_export_extra() -> None:
    """Skip unless the export extra is installed; checked without importing ultralytics (which patches PIL)."""
    import importlib.util

    import pytest

    for module in ("ultralytics", "segment_anything", "onnx"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not installed: the export extra, pip install -e '.[export]'")


def scene(shape: tuple[int, int], seed: int) -> np.ndarray:
    """An RGB image of flat-coloured boxes and discs on a plain wall: edges and regions a network responds to."""
    rng = np.random.default_rng(seed)
    h, w = shape
    image = np.full((h, w, 3), rng.integers(60, 200, 3), np.uint8)
    for _ in range(8):
        colour = tuple(int(v) for v in rng.integers(0, 255, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        cv2.rectangle(
            image, (x, y), (x + int(rng.integers(40, w // 3)), y + int(rng.integers(40, h // 3))), colour, -1
        )
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(image, centre, int(rng.integers(20, h // 5)), tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
    return image


def random_yoloe(seed: int = 0, names: list[str] = NAMES) -> Any:
    """ultralytics' YOLOE-11n segmentation model (its real YAML), random weights, `names` set as its classes."""
    import torch

    from oval.export._ultralytics import ultralytics

    torch.manual_seed(seed)
    model = ultralytics().YOLOE("yoloe-11n-seg.yaml")
    net = model.model
    norms = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for bn in norms:
        bn.reset_running_stats()
        bn.momentum = None  # a cumulative average over the calibration batch
    net.train()
    with torch.no_grad():
        batch = np.stack([scene((640, 640), seed + 100 + i) for i in range(4)])
        net(torch.from_numpy(batch).permute(0, 3, 1, 2).float() / 255)
    net.eval()
    generator = torch.Generator().manual_seed(seed)
    embeddings = torch.nn.functional.normalize(torch.randn(1, len(names), 512, generator=generator), dim=-1)
    model.set_classes(names, embeddings)
    # BNContrastiveHead: score = sigmoid(<x, w> * exp(logit_scale) + bias). A cooler temperature spreads the
    # scores; the bias is then shifted so the 40th best anchor of a calibration scene scores 0.5.
    heads = net.model[-1].cv4
    for head in heads:
        head.logit_scale.data.fill_(-2.0)
    with torch.no_grad():
        image = torch.from_numpy(scene((640, 640), seed + 99)).permute(2, 0, 1)[None].float() / 255
        out = net(image)
        out = out[0] if isinstance(out, (list, tuple)) else out
        out = out[0] if isinstance(out, (list, tuple)) else out  # (boxes+scores+coeffs, protos), maybe nested
        scores = out[0, 4 : 4 + len(names)].amax(0).clamp(1e-6, 1 - 1e-6)
    logits = torch.log(scores / (1 - scores))
    shift = -float(logits.topk(40).values[-1])
    for head in heads:
        head.bias.data += shift
    return model


def small_sam(seed: int = 0) -> Any:
    """segment-anything's Sam with a 2-block, 64-wide ViT encoder (window and global attention, relative
    positions) and the real PromptEncoder, MaskDecoder and TwoWayTransformer at their released sizes."""
    import torch
    from segment_anything.modeling import ImageEncoderViT, MaskDecoder, PromptEncoder, Sam, TwoWayTransformer

    torch.manual_seed(seed)
    encoder = ImageEncoderViT(
        depth=2,
        embed_dim=64,
        img_size=1024,
        mlp_ratio=4,
        norm_layer=partial(torch.nn.LayerNorm, eps=1e-6),
        num_heads=2,
        patch_size=16,
        qkv_bias=True,
        use_rel_pos=True,
        global_attn_indexes=[1],
        window_size=14,
        out_chans=256,
    )
    sam = Sam(
        image_encoder=encoder,
        prompt_encoder=PromptEncoder(
            embed_dim=256, image_embedding_size=(64, 64), input_image_size=(1024, 1024), mask_in_chans=16
        ),
        mask_decoder=MaskDecoder(
            num_multimask_outputs=3,
            transformer=TwoWayTransformer(depth=2, embedding_dim=256, mlp_dim=2048, num_heads=8),
            transformer_dim=256,
            iou_head_depth=3,
            iou_head_hidden_dim=256,
        ),
        pixel_mean=[123.675, 116.28, 103.53],
        pixel_std=[58.395, 57.12, 57.375],
    )
    return sam.eval()


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def box_iou(a: Any, b: Any) -> float:
    x1, y1, x2, y2 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x2 - x1) * max(0.0, y2 - y1)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def ultralytics_detections(model: Any, image: np.ndarray, agnostic: bool = True) -> list[dict]:
    """ultralytics' segment predictor on an RGB image (it takes BGR), the square letterbox of the export."""
    (result,) = model.predict(
        np.ascontiguousarray(image[..., ::-1]),
        conf=CONF,
        iou=IOU,
        imgsz=640,
        rect=False,
        retina_masks=True,
        max_det=300,
        agnostic_nms=agnostic,
        verbose=False,
    )
    if result.masks is None:
        return []
    boxes, scores = result.boxes.xyxy.numpy(), result.boxes.conf.numpy()
    classes, masks = result.boxes.cls.numpy().astype(int), result.masks.data.numpy().astype(bool)
    return [
        {"box": b, "score": float(s), "label": NAMES[c], "mask": m}
        for b, s, c, m in zip(boxes, scores, classes, masks, strict=True)
    ]


def match_detections(reference: list[dict], ours: list) -> tuple[list[tuple[dict, Any]], list[dict], list]:
    """(pairs, reference only, OVAL only): pairs of the same label by greedy box IoU > 0.9, best score first."""
    pairs, left = [], dict(enumerate(ours))
    for ref in sorted(reference, key=lambda r: -r["score"]):
        candidates = [(i, d) for i, d in left.items() if d.label == ref["label"]]
        best = max(candidates, key=lambda c: box_iou(c[1].box, ref["box"]), default=None)
        if best is not None and box_iou(best[1].box, ref["box"]) > 0.9:
            pairs.append((ref, best[1]))
            del left[best[0]]
    matched = {id(r) for r, _ in pairs}
    return pairs, [r for r in reference if id(r) not in matched], list(left.values())


def explained(unmatched: dict | Any, same_side: list, conf: float, iou: float, agnostic: bool) -> bool:
    """Whether a detection only one side has sits on a decision boundary that float noise can flip (torch and
    ONNX Runtime differ by ~1e-5 in scores and ~0.02 px in boxes): its score at the confidence threshold, or
    its IoU with a better detection of the same side at the NMS threshold."""
    get = (lambda d, k: d[k]) if isinstance(unmatched, dict) else (lambda d, k: getattr(d, k))  # noqa: E731
    if abs(get(unmatched, "score") - conf) < 1e-4:
        return True
    better = [
        d
        for d in same_side
        if get(d, "score") > get(unmatched, "score") and (agnostic or get(d, "label") == get(unmatched, "label"))
    ]
    return any(abs(box_iou(get(d, "box"), get(unmatched, "box")) - iou) < 5e-3 for d in better)
