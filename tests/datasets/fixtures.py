"""Small datasets in their real layouts, written by the tests."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np


def jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return data.tobytes()


def write_sens(path: Path, images: list[np.ndarray], poses: list[np.ndarray]) -> list[int]:
    """A SensorData v4 file with JPEG colour and dummy depth; returns each colour JPEG's byte offset."""
    h, w = images[0].shape[:2]
    k = np.array([[577.0, 0, w / 2, 0], [0, 577.0, h / 2, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
    name = b"StructureSensor"
    out = bytearray()
    out += struct.pack("<I", 4) + struct.pack("<Q", len(name)) + name
    for m in (k, np.eye(4, dtype=np.float32), k, np.eye(4, dtype=np.float32)):
        out += m.astype("<f4").tobytes()
    out += struct.pack("<ii", 2, 1)  # jpeg colour, zlib depth
    out += struct.pack("<4I", w, h, w // 2, h // 2) + struct.pack("<f", 1000.0) + struct.pack("<Q", len(images))
    offsets = []
    for i, (image, pose) in enumerate(zip(images, poses, strict=True)):
        color, depth = jpeg(image), bytes(17 + i)
        out += pose.astype("<f4").tobytes() + struct.pack("<4Q", 1000 * i, 1000 * i, len(color), len(depth))
        offsets.append(len(out))
        out += color + depth
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bytes(out))
    return offsets


def pose_at(x: float) -> np.ndarray:
    m = np.eye(4, dtype=np.float32)
    m[0, 3] = x
    return m


def write_json(path: Path, value: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(value))
