"""The ONNX vision adapters: YOLOE (sparse detections with masks) and SAM (promptable masks).

Sessions are created lazily inside the worker (the driver only asks for identities), with the configured
execution providers; when the first provider asked for is not the one ONNX Runtime actually uses (e.g. CUDA
libraries missing), a warning says so instead of silently running on the CPU.
"""

from __future__ import annotations

import ast
import hashlib
import logging
import os
from functools import cache
from typing import Any

import cv2
import numpy as np

from oval.adapters.base import Detection, Mask, ModelError
from oval.config import DetectorModelConfig, SegmentorModelConfig

log = logging.getLogger(__name__)
PIXEL_MEAN = np.array([123.675, 116.28, 103.53], np.float32)
PIXEL_STD = np.array([58.395, 57.12, 57.375], np.float32)


@cache
def file_sha256(path: str, size: int, mtime: float) -> str:
    """Content hash of a model file (cached per size and mtime): the model's identity in fingerprints."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()[:16]


def model_identity(path: str) -> str:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise FileNotFoundError(f"{path}: model file not found ({exc.strerror})") from exc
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


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping the aspect ratio and pad with 114 to size x size, as ultralytics' LetterBox does."""
    h, w = image.shape[:2]
    r = min(size / h, size / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    dw, dh = (size - nw) / 2, (size - nh) / 2
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR) if (nw, nh) != (w, h) else image
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    padded = cv2.copyMakeBorder(resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return padded, r, (left, top)


def _nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, iou: float) -> list[int]:
    """Class-aware NMS: boxes of different classes never suppress each other (offset by class, as ultralytics)."""
    shifted = boxes + (classes[:, None] * 7680.0)
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(shifted[i, 0], shifted[rest, 0])
        yy1 = np.maximum(shifted[i, 1], shifted[rest, 1])
        xx2 = np.minimum(shifted[i, 2], shifted[rest, 2])
        yy2 = np.minimum(shifted[i, 3], shifted[rest, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
        ious = inter / np.maximum(area(shifted[i]) + area(shifted[rest]) - inter, 1e-9)
        order = rest[ious <= iou]
    return keep


class YoloeDetector:
    """A YOLOE segmentation export with its vocabulary baked in (class names in the ONNX metadata)."""

    def __init__(self, cfg: DetectorModelConfig) -> None:
        self.cfg = cfg
        self._session: Any = None
        self.names: list[str] = []

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "yoloe-onnx",
            "sha256": model_identity(self.cfg.path),
            "conf": self.cfg.conf,
            "iou": self.cfg.iou,
            "max_det": self.cfg.max_det,
        }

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
        boxed, r, (left, top) = letterbox(image, self.size)
        tensor = (boxed.astype(np.float32) / 255.0).transpose(2, 0, 1)[None]
        out0, protos = session.run(None, {session.get_inputs()[0].name: tensor})
        if out0.ndim != 3 or protos.ndim != 4:
            return ModelError("parse", f"unexpected YOLOE outputs {out0.shape} and {protos.shape}")
        nm = protos.shape[1]
        if out0.shape[2] == 6 + nm:  # end-to-end head: [1, 300, x1 y1 x2 y2 score class + coeffs], no NMS
            pred = out0[0]
            pred = pred[pred[:, 4] > self.cfg.conf]
            boxes, scores, classes, coeffs = pred[:, :4], pred[:, 4], pred[:, 5].astype(int), pred[:, 6:]
        else:  # [1, 4 + nc + 32, N]: cx cy w h, class scores, coeffs -> class-aware NMS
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
            order = _nms(boxes, scores, classes, self.cfg.iou)
            boxes, scores, classes, coeffs = boxes[order], scores[order], classes[order], coeffs[order]
        boxes, scores, classes, coeffs = (a[: self.cfg.max_det] for a in (boxes, scores, classes, coeffs))
        ph, pw = protos.shape[2:]
        logits = (coeffs @ protos[0].reshape(nm, -1)).reshape(-1, ph, pw)
        detections = []
        for box, score, cls, logit in zip(boxes, scores, classes, logits, strict=True):
            # Masks: logits > 0 (= sigmoid > 0.5) at the prototype size, cropped to the box, upsampled to the
            # letterboxed frame, the padding removed, then resized to the original image.
            sx, sy = pw / self.size, ph / self.size
            crop = np.zeros_like(logit, bool)
            x1, y1, x2, y2 = (int(round(v)) for v in (box[0] * sx, box[1] * sy, box[2] * sx, box[3] * sy))
            crop[max(0, y1) : max(0, y2), max(0, x1) : max(0, x2)] = True
            full = cv2.resize(
                ((logit > 0) & crop).astype(np.uint8), (self.size, self.size), interpolation=cv2.INTER_LINEAR
            )
            nh, nw = int(round(h * r)), int(round(w * r))
            full = full[top : top + nh, left : left + nw]
            mask = cv2.resize(full, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
            if not mask.any():
                continue
            label = self.names[int(cls)] if 0 <= int(cls) < len(self.names) else None
            detections.append(Detection(mask=mask, score=float(np.clip(score, 0, 1)), label=label))
        return detections


class SamSegmentor:
    """SAM: the image embedding once per image (encoder), then prompt points through the official decoder."""

    def __init__(self, cfg: SegmentorModelConfig) -> None:
        self.cfg = cfg
        self._encoder: Any = None
        self._decoder: Any = None

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "sam-onnx",
            "encoder": model_identity(self.cfg.encoder),
            "decoder": model_identity(self.cfg.decoder),
        }

    def _load(self) -> None:
        if self._encoder is None:
            self._encoder = open_session(self.cfg.encoder, self.cfg.providers)
            self._decoder = open_session(self.cfg.decoder, self.cfg.providers)

    def prepare(self, image: np.ndarray) -> dict[str, Any]:
        self._load()
        h, w = image.shape[:2]
        scale = 1024 / max(h, w)
        nw, nh = int(w * scale + 0.5), int(h * scale + 0.5)
        resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        x = np.zeros((1024, 1024, 3), np.float32)
        x[:nh, :nw] = (resized - PIXEL_MEAN) / PIXEL_STD  # zero-pad bottom/right after normalising
        name = self._encoder.get_inputs()[0].name
        (embedding,) = self._encoder.run(None, {name: x.transpose(2, 0, 1)[None]})[:1]
        return {"embedding": embedding, "size": (h, w), "scale": (nw / w, nh / h)}

    def segment(self, prepared: dict[str, Any], points: list[tuple[int, int]]) -> list[Mask | ModelError]:
        h, w = prepared["size"]
        sx, sy = prepared["scale"]
        out: list[Mask | ModelError] = []
        for x, y in points:
            # One positive point plus the padding point SAM's decoder expects when no box is given.
            coords = np.array([[[x * sx, y * sy], [0.0, 0.0]]], np.float32)
            labels = np.array([[1, -1]], np.float32)
            feeds = {
                "image_embeddings": prepared["embedding"],
                "point_coords": coords,
                "point_labels": labels,
                "mask_input": np.zeros((1, 1, 256, 256), np.float32),
                "has_mask_input": np.zeros(1, np.float32),
                "orig_im_size": np.array([h, w], np.float32),
            }
            masks, ious = self._decoder.run(["masks", "iou_predictions"], feeds)
            if masks.shape[-2:] != (h, w):
                out.append(ModelError("parse", f"decoder returned {masks.shape[-2:]} masks for a {h}x{w} image"))
                continue
            best = int(np.argmax(ious[0]))
            logits = masks[0, best]
            # Stability as SAM's automatic generator measures it: a mask that changes a lot when the logit
            # threshold moves by one is unreliable, so its score drops to 0 and the dense loop skips it.
            loose = int((logits > -1.0).sum())
            stability = int((logits > 1.0).sum()) / loose if loose else 0.0
            score = float(np.clip(ious[0, best], 0, 1)) if stability >= self.cfg.stability_thresh else 0.0
            out.append(Mask(mask=logits > 0.0, score=score))
        return out


__all__ = ["SamSegmentor", "YoloeDetector", "letterbox", "model_identity", "open_session"]
