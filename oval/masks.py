"""Binary masks <-> COCO RLE, via pycocotools, plus the geometry the stages share."""

from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils


def encode_rle(mask: np.ndarray) -> str:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return rle["counts"].decode("ascii")


def decode_rle(counts: str, height: int, width: int) -> np.ndarray:
    # pycocotools gives 0/1 bytes: viewed as bool without a copy (column-major, as pycocotools decodes).
    return mask_utils.decode({"size": [height, width], "counts": counts.encode("ascii")}).view(bool)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the mask's pixels; zeros for an empty mask."""
    # OpenCV's scan of the mask, not np.nonzero: the same box without materialising every pixel's index
    # (0.3 against 6 ms for a 1296x968 mask).
    pixels = mask.view(np.uint8) if mask.dtype == bool and mask.flags.c_contiguous else mask.astype(np.uint8)
    x, y, w, h = cv2.boundingRect(pixels)
    return int(x), int(y), int(w), int(h)
