"""Binary masks <-> COCO RLE, via pycocotools, plus the geometry the stages share."""

from __future__ import annotations

import cv2
import numpy as np
from pycocotools import mask as mask_utils


def _bytes(mask: np.ndarray) -> np.ndarray:
    """The mask as 0/1 uint8 for OpenCV: a view of a bool mask, a copy of any other."""
    return mask.view(np.uint8) if mask.dtype == bool else (mask != 0).astype(np.uint8)


def encode_rle(mask: np.ndarray) -> str:
    # pycocotools runs down the columns (Fortran order). OpenCV's SIMD transpose gives that layout three
    # times as fast as numpy's strided copy (np.asfortranarray): 0.11 against 0.32 ms at 640x480.
    columns = cv2.transpose(_bytes(np.ascontiguousarray(mask))).T
    rle = mask_utils.encode(np.asfortranarray(columns))  # already Fortran-ordered: no copy
    return rle["counts"].decode("ascii")


def mask_area(mask: np.ndarray) -> int:
    """Pixels in the mask: OpenCV's count, 0.008 against numpy's 0.10 ms (sum) at 640x480."""
    return int(cv2.countNonZero(_bytes(mask)))


def overlap_area(mask: np.ndarray, other: np.ndarray) -> int:
    """Pixels in both masks."""
    return int(cv2.countNonZero(cv2.bitwise_and(_bytes(mask), _bytes(other))))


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
