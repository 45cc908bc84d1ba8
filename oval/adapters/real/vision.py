"""The ONNX vision adapters: YOLOE (sparse detections with masks) and SAM (promptable masks).

Sessions are created lazily inside the worker (the driver only asks for identities), with the configured
execution providers; when the first provider asked for is not the one ONNX Runtime actually uses (e.g. CUDA
libraries missing), a warning says so instead of silently running on the CPU.
"""

from __future__ import annotations

import ast
import hashlib
import logging
import math
import os
from functools import cache
from typing import Any, NamedTuple

import cv2
import numpy as np
from PIL import Image

from oval.adapters.base import Detection, Mask, ModelError
from oval.config import DetectorModelConfig, SegmentorModelConfig
from oval.masks import BoxMask
from oval.paths import display_path

log = logging.getLogger(__name__)
PIXEL_MEAN = np.array([123.675, 116.28, 103.53], np.float32)
PIXEL_STD = np.array([58.395, 57.12, 57.375], np.float32)


@cache
def file_sha256(path: str, size: int, mtime: float) -> str:
    """Content hash of a model file (cached per size and mtime): the model's identity in fingerprints."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


class ModelFileMissing(ValueError):
    """A model file the models config names is not there: the config's mistake (exit 2, nothing left behind),
    not a fault of the machine."""


EXPORTS = {  # the command that writes each role's ONNX files, for the error that finds one missing
    "detector": "yoloe --checkpoint yoloe-11l-seg.pt",
    "segmentor": "sam --checkpoint sam_vit_h_4b8939.pth --model-type vit_h",
}


def model_file(path: str, role: str) -> os.stat_result:
    """The stat of `role`'s model file, or `ModelFileMissing` saying what writes it."""
    try:
        return os.stat(path)
    except OSError as exc:
        raise ModelFileMissing(
            f"{display_path(path)}: model file not found ({exc.strerror}); `oval models export {EXPORTS[role]} "
            "--out DIR` writes it and the models.yaml entry naming it"
        ) from exc


def model_identity(path: str, role: str) -> str:
    """The content hash of `role`'s model file (cached per size and mtime)."""
    st = model_file(path, role)
    return file_sha256(path, st.st_size, st.st_mtime)


def open_session(path: str, providers: list[str], threads: int = 0) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    if threads:
        options.intra_op_num_threads = threads
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    available = set(ort.get_available_providers())
    wanted = [p for p in providers if p in available] or ["CPUExecutionProvider"]
    session = ort.InferenceSession(path, sess_options=options, providers=wanted)
    used = session.get_providers()
    if providers and used[0] != providers[0]:
        log.warning("%s: asked for %s but ONNX Runtime uses %s", path, providers[0], used[0])
    return session


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resize keeping the aspect ratio and pad with 114 to size x size, as ultralytics' LetterBox does."""
    h, w = image.shape[:2]
    r = min(size / h, size / w)
    nw, nh = max(round(w * r), 1), max(round(h * r), 1)
    dw, dh = (size - nw) / 2, (size - nh) / 2
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) else image
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    padded = cv2.copyMakeBorder(resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return padded, r, (left, top)


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray | None, iou: float) -> np.ndarray:
    """Indices kept by NMS, best score first (OpenCV's; boxes are x1 y1 x2 y2): across all classes when `classes`
    is None, else within each class only."""
    if not len(boxes):
        return np.zeros(0, int)
    xywh = np.concatenate([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]], axis=1).astype(np.float64).tolist()
    confidences = scores.astype(float).tolist()
    if classes is None:
        keep = cv2.dnn.NMSBoxes(xywh, confidences, 0.0, iou)
    else:
        keep = cv2.dnn.NMSBoxesBatched(xywh, confidences, classes.tolist(), 0.0, iou)
    return np.asarray(keep, int).reshape(-1)


def letterbox_geometry(shape: tuple[int, int], size: int) -> tuple[float, float, int, int, int, int]:
    """(gain_x, gain_y, pad_x, pad_y, content_w, content_h) of an image of `shape` letterboxed to `size`."""
    h, w = shape
    gain = min(size / h, size / w)
    nh, nw = max(round(h * gain), 1), max(round(w * gain), 1)
    return nw / w, nh / h, round((size - nw) / 2 - 0.1), round((size - nh) / 2 - 0.1), nw, nh


def boxes_to_image(boxes: np.ndarray, shape: tuple[int, int], size: int) -> np.ndarray:
    """Letterboxed-frame x1 y1 x2 y2 back to the original image (ultralytics' scale_boxes, then clipped)."""
    gx, gy, px, py, _, _ = letterbox_geometry(shape, size)
    out = boxes.astype(np.float32).copy()
    out[:, [0, 2]] = ((out[:, [0, 2]] - px) / gx).clip(0, shape[1])
    out[:, [1, 3]] = ((out[:, [1, 3]] - py) / gy).clip(0, shape[0])
    return out


def masks_to_image(logits: np.ndarray, boxes: np.ndarray, shape: tuple[int, int]) -> list[BoxMask]:
    """Prototype-resolution mask logits (n, mh, mw) to boolean masks of the original image, cropped to `boxes`.

    The steps of ultralytics' `process_mask_native` (its `retina_masks=True` path): upsample the logits by the
    smallest factor that puts the letterbox padding on whole pixels, cut the padding away, resize bilinearly to
    the image, threshold at 0 (= sigmoid 0.5), and keep only the pixels whose centre column and row lie in the box.

    Each mask is kept as the pixels of its box (`BoxMask`, tight), never as a whole frame: 300 detections of a
    12-megapixel photo were 3.6 GB of whole-frame masks, and propose keeps only the boxes anyway.
    """
    n, mh, mw = logits.shape
    h, w = shape
    gain = min(4 * mh / h, 4 * mw / w)
    pad = (4 * mh - max(round(h * gain), 1)) | (4 * mw - max(round(w * gain), 1))
    f = 4 // math.gcd(4, pad | pad // 2)
    sh, sw = mh * f, mw * f
    g = min(sh / h, sw / w)
    ch, cw = max(round(h * g), 1), max(round(w * g), 1)
    top, left = round((sh - ch) / 2 - 0.1), round((sw - cw) / 2 - 0.1)
    out: list[BoxMask] = []
    # OpenCV resizes up to 512 channels at once; chunks keep the float intermediate near 64 MB.
    step = max(1, min(256, (16 << 20) // (h * w)))
    for i in range(0, n, step):
        chunk = np.ascontiguousarray(logits[i : i + step].transpose(1, 2, 0))
        if f > 1:
            chunk = cv2.resize(chunk, (sw, sh), interpolation=cv2.INTER_LINEAR)
        chunk = chunk.reshape(sh, sw, -1)[top : top + ch, left : left + cw]
        if (ch, cw) != (h, w):
            chunk = cv2.resize(np.ascontiguousarray(chunk), (w, h), interpolation=cv2.INTER_LINEAR)
        chunk = chunk.reshape(h, w, -1)
        for k, (x1, y1, x2, y2) in enumerate(boxes[i : i + step]):
            # Pixel column c is kept when x1 <= c < x2, i.e. ceil(x1) <= c < ceil(x2): only the box's pixels.
            c0, c1, r0, r1 = (max(0, math.ceil(float(v))) for v in (x1, x2, y1, y2))
            crop = np.ascontiguousarray(chunk[r0:r1, c0:c1, k] > 0)
            out.append(BoxMask(crop, c0, r0, h, w).tight())
    return out


class YoloeDetector:
    """A YOLOE segmentation export with its vocabulary baked in (class names in the ONNX metadata).

    Decoding follows ultralytics' segment predictor with `retina_masks=True` on the exported graph's square
    input: letterbox, best class per anchor over `conf`, NMS (class-agnostic by default, as ultralytics' YOLOE
    predict does), `max_det`, boxes and masks mapped
    back to the original image. tests/adapters/test_vision_reference.py checks it against ultralytics itself.
    """

    def __init__(self, cfg: DetectorModelConfig) -> None:
        self.cfg = cfg
        self._session: Any = None
        self.names: list[str] = []

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "yoloe-onnx",
            "sha256": model_identity(self.cfg.path, "detector"),
            "conf": self.cfg.conf,
            "iou": self.cfg.iou,
            "max_det": self.cfg.max_det,
            "agnostic_nms": self.cfg.agnostic_nms,
        }

    def runtime(self) -> dict[str, str]:
        return {"provider": self._session.get_providers()[0]} if self._session is not None else {}

    def _load(self) -> Any:
        if self._session is None:
            self._session = open_session(self.cfg.path, self.cfg.providers, self.cfg.intra_op_threads)
            meta = self._session.get_modelmeta().custom_metadata_map
            names = meta.get("names")
            if names:
                parsed = ast.literal_eval(names)  # ultralytics writes a Python dict literal {0: 'person', ...}
                self.names = [parsed[k] for k in sorted(parsed)] if isinstance(parsed, dict) else list(parsed)
            shape = self._session.get_inputs()[0].shape
            self.size = int(shape[2]) if isinstance(shape[2], int) else 640
        return self._session

    def detect(self, images: list[np.ndarray]) -> list[list[Detection] | ModelError]:
        return [self._detect(im) for im in images]

    def _detect(self, image: np.ndarray) -> list[Detection] | ModelError:
        session = self._load()
        h, w = image.shape[:2]
        boxed, _, _ = letterbox(image, self.size)  # RGB already: the network's channel order
        tensor = (boxed.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        out0, protos = session.run(None, {session.get_inputs()[0].name: tensor})
        if out0.ndim != 3 or protos.ndim != 4:
            return ModelError("parse", f"unexpected YOLOE outputs {out0.shape} and {protos.shape}")
        nm = protos.shape[1]
        if out0.shape[2] == 6 + nm:  # end-to-end head: [1, 300, x1 y1 x2 y2 score class + coeffs], no NMS
            pred = out0[0]
            pred = pred[pred[:, 4] > self.cfg.conf]
            boxes, scores, classes, coeffs = pred[:, :4], pred[:, 4], pred[:, 5].astype(int), pred[:, 6:]
        else:  # [1, 4 + nc + 32, N]: cx cy w h, class scores, coeffs -> NMS
            pred = out0[0].T
            nc = pred.shape[1] - 4 - nm
            cls_scores = pred[:, 4 : 4 + nc]
            classes = cls_scores.argmax(1)
            scores = cls_scores.max(1)
            keep = scores > self.cfg.conf
            pred, classes, scores = pred[keep], classes[keep], scores[keep]
            cx, cy, bw, bh = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
            boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
            coeffs = pred[:, 4 + nc :]
            order = nms(boxes, scores, None if self.cfg.agnostic_nms else classes, self.cfg.iou)
            boxes, scores, classes, coeffs = boxes[order], scores[order], classes[order], coeffs[order]
        boxes, scores, classes, coeffs = (a[: self.cfg.max_det] for a in (boxes, scores, classes, coeffs))
        if not len(boxes):
            return []
        boxes = boxes_to_image(boxes, (h, w), self.size)
        ph, pw = protos.shape[2:]
        logits = (coeffs @ protos[0].reshape(nm, -1)).reshape(-1, ph, pw)
        masks = masks_to_image(logits, boxes, (h, w))
        detections = []
        for box, score, cls, mask in zip(boxes, scores, classes, masks, strict=True):
            if not mask.crop.any():  # ultralytics drops detections whose mask is empty
                continue
            label = self.names[int(cls)] if 0 <= int(cls) < len(self.names) else None
            x1, y1, x2, y2 = (float(v) for v in box)
            score = float(np.clip(score, 0, 1))
            detections.append(Detection(mask=mask, score=score, label=label, box=(x1, y1, x2, y2)))
        return detections


def stability_score(logits: np.ndarray, threshold: float = 0.0, offset: float = 1.0) -> np.ndarray:
    """IoU of the masks at `threshold + offset` and `threshold - offset`, per mask (SAM's
    `calculate_stability_score`): a mask that changes a lot when the threshold moves is unreliable."""
    inside = (logits > threshold + offset).sum(axis=(-2, -1))
    loose = (logits > threshold - offset).sum(axis=(-2, -1))
    return np.where(loose > 0, inside / np.maximum(loose, 1), 0.0)


def sam_input_size(shape: tuple[int, int], side: int = 1024) -> tuple[int, int]:
    """(height, width) after SAM's ResizeLongestSide: the long side becomes `side`, each rounded half up."""
    h, w = shape
    scale = side / max(h, w)
    return int(h * scale + 0.5), int(w * scale + 0.5)


class Decoded(NamedTuple):
    logits: np.ndarray  # float HxW at the image's size; the mask is logits > 0
    iou: float  # the decoder's predicted IoU
    token: int  # which of the decoder's mask tokens (0 = single-mask answer, 1-3 = multimask)


class SamSegmentor:
    """SAM: the image embedding once per image (encoder), then prompt points through the official decoder.

    Preprocessing and mask postprocessing follow `SamPredictor` (PIL bilinear resize of the long side to 1024,
    normalise, zero-pad; low-resolution logits upscaled to 1024, cropped, resized to the image). The masks are
    upscaled here from `low_res_masks`, not taken from the decoder's `masks` output, because segment-anything
    1.0's export bakes the dummy image's aspect ratio into that output's crop. For one point, the best of the
    three multimask outputs by predicted IoU is chosen, as `SamPredictor.predict(multimask_output=True)` is
    used. tests/adapters/test_vision_reference.py checks all of it against segment-anything itself.
    """

    def __init__(self, cfg: SegmentorModelConfig) -> None:
        self.cfg = cfg
        self._encoder: Any = None
        self._decoder: Any = None

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "sam-onnx",
            "encoder": model_identity(self.cfg.encoder, "segmentor"),
            "decoder": model_identity(self.cfg.decoder, "segmentor"),
        }

    def runtime(self) -> dict[str, str]:
        if self._encoder is None:
            return {}
        return {"encoder": self._encoder.get_providers()[0], "decoder": self._decoder.get_providers()[0]}

    def _load(self) -> None:
        if self._encoder is None:
            self._encoder = open_session(self.cfg.encoder, self.cfg.providers)
            self._decoder = open_session(self.cfg.decoder, self.cfg.providers)

    def prepare(self, image: np.ndarray) -> dict[str, Any]:
        self._load()
        h, w = image.shape[:2]
        nh, nw = sam_input_size((h, w))
        # PIL's bilinear resize (antialiased when shrinking), as segment-anything's ResizeLongestSide.
        resized = np.asarray(Image.fromarray(image).resize((nw, nh), Image.Resampling.BILINEAR), np.float32)
        x = np.zeros((1024, 1024, 3), np.float32)
        x[:nh, :nw] = (resized - PIXEL_MEAN) / PIXEL_STD  # zero-pad bottom/right after normalising
        name = self._encoder.get_inputs()[0].name
        (embedding,) = self._encoder.run(None, {name: x.transpose(2, 0, 1)[None]})[:1]
        return {"embedding": embedding, "size": (h, w), "input_size": (nh, nw)}

    def decode(self, prepared: dict[str, Any], point: tuple[int, int]) -> Decoded | ModelError:
        """The chosen mask's logits at the image's size, its predicted IoU and its mask token, for one point."""
        h, w = prepared["size"]
        nh, nw = prepared["input_size"]
        x, y = point
        # One positive point plus the padding point SAM's prompt encoder adds when no box is given.
        coords = np.array([[[x * nw / w, y * nh / h], [0.0, 0.0]]], np.float32)
        feeds = {
            "image_embeddings": prepared["embedding"],
            "point_coords": coords,
            "point_labels": np.array([[1, -1]], np.float32),
            "mask_input": np.zeros((1, 1, 256, 256), np.float32),
            "has_mask_input": np.zeros(1, np.float32),
            "orig_im_size": np.array([h, w], np.float32),
        }
        ious, low = self._decoder.run(["iou_predictions", "low_res_masks"], feeds)
        if low.ndim != 4 or low.shape[2:] != (256, 256) or ious.shape != low.shape[:2]:
            return ModelError("parse", f"decoder returned low_res_masks {low.shape} and iou_predictions {ious.shape}")
        # 4 outputs: token 0 is the single-mask answer SAM uses for several points; one point takes the best of
        # the other three. 1 output: the export already chose (return_single_mask).
        best = 1 + int(np.argmax(ious[0, 1:])) if ious.shape[1] > 1 else 0
        up = cv2.resize(low[0, best], (1024, 1024), interpolation=cv2.INTER_LINEAR)[:nh, :nw]
        full = cv2.resize(np.ascontiguousarray(up), (w, h), interpolation=cv2.INTER_LINEAR)
        return Decoded(logits=full, iou=float(ious[0, best]), token=best)

    def segment(self, prepared: dict[str, Any], points: list[tuple[int, int]]) -> list[Mask | ModelError]:
        out: list[Mask | ModelError] = []
        for point in points:
            answer = self.decode(prepared, point)
            if isinstance(answer, ModelError):
                out.append(answer)
                continue
            # A mask whose stability is under the threshold scores 0, so the dense loop skips it.
            stable = float(stability_score(answer.logits)) >= self.cfg.stability_thresh
            out.append(Mask(mask=answer.logits > 0.0, score=float(np.clip(answer.iou, 0, 1)) if stable else 0.0))
        return out


__all__ = [
    "SamSegmentor",
    "YoloeDetector",
    "nms",
    "letterbox",
    "ModelFileMissing",
    "model_file",
    "model_identity",
    "open_session",
    "stability_score",
]
