"""Pixel measurements shared by the fake adapters: colour naming, shape features, category guesses.

The fakes recognise objects only through these measurements plus the demo catalogue's general
appearance knowledge, so their answers come from the pixels and are wrong where the pixels mislead.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from oval.catalog import ALL_CATEGORIES, CATEGORIES, COLOURS, FLOOR, WALL
from oval.masks import BoxMask, MaskLike

COLOUR_NAMES = list(COLOURS)
_PALETTE = np.array([COLOURS[n] for n in COLOUR_NAMES], np.float32)


def colour_name(rgb: np.ndarray) -> str:
    return COLOUR_NAMES[int(np.argmin(((_PALETTE - rgb.astype(np.float32)) ** 2).sum(axis=1)))]


def _build_lut() -> np.ndarray:
    # Nearest named colour for every 8-level cell of RGB space: quantising becomes one table lookup.
    centres = np.arange(32, dtype=np.float32) * 8 + 4
    grid = np.stack(np.meshgrid(centres, centres, centres, indexing="ij"), axis=-1).reshape(-1, 1, 3)
    return ((grid - _PALETTE[None]) ** 2).sum(axis=2).argmin(axis=1).reshape(32, 32, 32).astype(np.uint8)


_LUT = _build_lut()


def quantize(image: np.ndarray) -> np.ndarray:
    """Index of the nearest named colour for every pixel (HxW uint8)."""
    q = image >> 3
    return _LUT[q[..., 0], q[..., 1], q[..., 2]]


@dataclass(frozen=True)
class RegionFeatures:
    colour: str
    shape: str  # rect | circle | ellipse | irregular
    aspect: float  # height / width of the bounding box
    height_fraction: float
    area_fraction: float
    zone: str  # wall | floor | surface
    position: str  # e.g. 'upper left'


def features(image: np.ndarray, mask: MaskLike) -> RegionFeatures:
    """The region's measurements, from a whole-frame mask or from a `BoxMask` (then over its box only: the
    same numbers, at the cost of the box instead of the frame)."""
    if isinstance(mask, BoxMask):
        crop, ox, oy = mask.crop, mask.x, mask.y
    else:
        crop, ox, oy = mask, 0, 0
    h_img, w_img = mask.shape
    ys, xs = np.nonzero(crop)
    area = len(xs)
    x0, x1, y0, y1 = xs.min() + ox, xs.max() + 1 + ox, ys.min() + oy, ys.max() + 1 + oy
    bw, bh = x1 - x0, y1 - y0
    colour = colour_name(np.median(image[oy : oy + crop.shape[0], ox : ox + crop.shape[1]][crop], axis=0))
    # A zero border, so the contour of a region on the box's edge is traced as in the whole frame.
    padded = cv2.copyMakeBorder(crop.view(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    contours, _ = cv2.findContours(padded, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    perimeter = sum(cv2.arcLength(c, True) for c in contours) or 1.0
    circularity = 4 * np.pi * area / perimeter**2
    extent = area / float(bw * bh)
    aspect = bh / float(bw)
    if extent > 0.88:
        shape = "rect"
    elif circularity > 0.8 and 0.85 < aspect < 1.18:
        shape = "circle"
    elif circularity > 0.7 and 0.7 < extent < 0.85:
        shape = "ellipse"
    else:
        shape = "irregular"
    bottom = y1 / h_img
    zone = "floor" if bottom > 0.72 else "wall" if bottom < 0.5 else "surface"
    # The frame's mean coordinate from the exact integer sum: ys.mean() + oy could round differently.
    cy, cx = (int(ys.sum()) + oy * area) / area / h_img, (int(xs.sum()) + ox * area) / area / w_img
    vertical = "upper" if cy < 0.34 else "lower" if cy > 0.66 else "middle"
    horizontal = "left" if cx < 0.34 else "right" if cx > 0.66 else "centre"
    position = "centre" if (vertical, horizontal) == ("middle", "centre") else f"{vertical} {horizontal}"
    return RegionFeatures(colour, shape, aspect, bh / h_img, area / float(h_img * w_img), zone, position)


_SHAPE_OF = {
    "rect": "rect",
    "circle": "circle",
    "ellipse": "ellipse",
    "window": "rect",
    "frame": "rect",
    "clock": "circle",
    "chair": "irregular",
    "table": "irregular",
    "plant": "irregular",
    "lamp": "irregular",
    "stuff": "irregular",
}


def category_scores(f: RegionFeatures) -> list[tuple[float, str]]:
    """Categories ranked by how well the region's look fits them, best first (ties in catalogue order)."""
    if f.area_fraction > 0.2:  # only stuff covers a fifth of the frame
        return [
            (5.0, WALL.name if f.zone != "floor" else FLOOR.name),
            (1.0, FLOOR.name if f.zone != "floor" else WALL.name),
        ]
    scored = []
    for order, cat in enumerate(CATEGORIES):
        s = 2.0 if f.colour in cat.colours else 0.0
        s += 2.0 if _SHAPE_OF[cat.shape] == f.shape else 0.0
        lo, hi = cat.aspect
        s += 1.5 if lo * 0.85 <= f.aspect <= hi * 1.15 else -min(2.0, abs(np.log(f.aspect / ((lo + hi) / 2))))
        lo, hi = cat.height
        s += 1.5 if lo * 0.7 <= f.height_fraction <= hi * 1.3 else -1.0
        s += 1.0 if cat.zone == f.zone else 0.0
        scored.append((s, -order, cat.name))
    scored.sort(reverse=True)
    return [(s, name) for s, _, name in scored]


def known_category(label: str) -> str | None:
    """The catalogue category a label names (its head noun phrase), if any."""
    for name in sorted(ALL_CATEGORIES, key=len, reverse=True):
        if label.endswith(name):
            return name
    return None


def _flood(image: np.ndarray, x: int, y: int, tolerance: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """OpenCV's flood mask (one pixel wider all round than the image) of the fixed-range fill from (x, y), and
    the (x, y, w, h) of the filled pixels."""
    h, w = image.shape[:2]
    flood = np.zeros((h + 2, w + 2), np.uint8)
    tol = (tolerance,) * 3
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (1 << 8)
    # MASK_ONLY leaves the pixels alone, but OpenCV still refuses a read-only array (decoded frames are).
    _, _, _, rect = cv2.floodFill(
        image if image.flags.writeable else image.copy(), flood, (int(x), int(y)), 0, tol, tol, flags
    )
    return flood, rect


def grow_region(image: np.ndarray, x: int, y: int, tolerance: int) -> np.ndarray:
    """Pixels 4-connected to (x, y) whose colour is within `tolerance` of the seed's (a fixed-range flood fill)."""
    flood, _ = _flood(image, x, y, tolerance)
    return flood[1:-1, 1:-1].astype(bool)


def grow_box(image: np.ndarray, x: int, y: int, tolerance: int) -> BoxMask:
    """`grow_region` as a `BoxMask`: the frame's pixels are never copied, only the filled box's."""
    flood, (bx, by, bw, bh) = _flood(image, x, y, tolerance)
    h, w = image.shape[:2]
    return BoxMask(flood[1 + by : 1 + by + bh, 1 + bx : 1 + bx + bw].astype(bool), bx, by, h, w).tight()
