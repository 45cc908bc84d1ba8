"""Binary masks <-> COCO RLE, via pycocotools, plus the geometry the stages share.

A stage that reads masks back takes each as a `BoxMask`: the mask's pixels inside its bounding box, decoded
from the RLE column by column for the box's columns only. At 1296x968 a mask decodes in 0.18 CPU-ms instead
of pycocotools' 1.36 for the whole frame, and a shard of 32 dense frames (32 masks each, areas 0.1-40% of the
frame) holds about 100 MiB of masks instead of 1.2 GiB of whole-frame bool arrays (`make bench` part
`dam-memory`). Propose writes masks from their boxes too (`encode_box_rle`, pycocotools' strings).
"""

from __future__ import annotations

from dataclasses import dataclass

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


def mask_area(mask: MaskLike) -> int:
    """Pixels in the mask, a whole frame's or a box's: OpenCV's count, 0.008 against numpy's 0.10 ms (sum) at
    640x480."""
    return int(cv2.countNonZero(_bytes(mask.crop if isinstance(mask, BoxMask) else mask)))


def overlap_area(mask: np.ndarray, other: np.ndarray) -> int:
    """Pixels in both masks."""
    return int(cv2.countNonZero(cv2.bitwise_and(_bytes(mask), _bytes(other))))


def decode_rle(counts: str, height: int, width: int) -> np.ndarray:
    # pycocotools gives 0/1 bytes: viewed as bool without a copy (column-major, as pycocotools decodes).
    return mask_utils.decode({"size": [height, width], "counts": counts.encode("ascii")}).view(bool)


class CorruptRleError(ValueError):
    """An RLE string that is not a mask of the size it is stored with."""


def rle_runs(counts: str, height: int, width: int) -> np.ndarray:
    """The run lengths (int64, zeros first, down the columns) of pycocotools' compressed RLE string `counts`.

    pycocotools' own `rleFrString`, vectorised: each value is 5-bit groups, low group first, 0x20 marking
    "more", 0x10 in the last group the sign; from the fourth value on, each is a difference from the value
    two before it. Raises CorruptRleError for a string that is not runs summing to `height` x `width` pixels
    (pycocotools decodes such a string without a check, past the end of its buffer if the runs are long)."""
    codes = np.frombuffer(counts.encode("ascii"), np.uint8).astype(np.int64) - 48
    if codes.size == 0 or codes.min() < 0 or codes.max() > 63:
        raise CorruptRleError(f"RLE of a {height}x{width} mask has characters outside pycocotools' alphabet")
    last = np.flatnonzero((codes & 0x20) == 0)  # each value's final group
    if last.size == 0 or last[-1] != codes.size - 1:
        raise CorruptRleError(f"RLE of a {height}x{width} mask ends inside a value")
    first = np.concatenate(([0], last[:-1] + 1))
    groups = last - first + 1
    if groups.max() > 12:  # 60 bits: far past any frame; more would overflow int64
        raise CorruptRleError(f"RLE of a {height}x{width} mask has a value of {groups.max()} groups")
    shifts = 5 * (np.arange(codes.size) - np.repeat(first, groups))
    values = np.add.reduceat((codes & 0x1F) << shifts, first)
    negative = (codes[last] & 0x10) != 0
    values[negative] -= np.left_shift(np.int64(1), 5 * groups[negative])
    runs = values.copy()
    runs[1::2] = np.cumsum(values[1::2])  # value m adds value m - 2 for m > 2: odd and even chains
    runs[2::2] = np.cumsum(values[2::2])
    if runs.min() < 0:
        raise CorruptRleError(f"RLE of a {height}x{width} mask has a negative run length")
    if int(runs.sum()) != height * width:
        raise CorruptRleError(f"RLE runs cover {int(runs.sum())} pixels, not the {height}x{width} mask's")
    return runs


def _columns(runs: np.ndarray, ends: np.ndarray, height: int, x0: int, x1: int) -> np.ndarray:
    """Columns x0 .. x1 - 1 of the mask with these runs (ending at `ends`), as a (x1 - x0, height) bool array."""
    lo, hi = x0 * height, x1 * height
    j0 = int(np.searchsorted(ends, lo, side="right"))  # the run holding pixel lo
    j1 = int(np.searchsorted(ends, hi - 1, side="right"))  # the run holding pixel hi - 1
    starts = ends[j0 : j1 + 1] - runs[j0 : j1 + 1]
    lengths = np.minimum(ends[j0 : j1 + 1], hi) - np.maximum(starts, lo)
    values = (np.arange(j0, j1 + 1) & 1).astype(bool)  # runs alternate, zeros first
    return np.repeat(values, lengths).reshape(x1 - x0, height)


@dataclass(frozen=True, eq=False)
class BoxMask:
    """A mask of a `height` x `width` frame as its pixels inside its bounding box: `crop` (bool, C order) has
    its top-left pixel at (x, y). An empty mask has an empty crop at (0, 0), as `bbox` gives zeros."""

    crop: np.ndarray
    x: int
    y: int
    height: int
    width: int

    @property
    def shape(self) -> tuple[int, int]:
        """The frame's (height, width), as a full mask's shape."""
        return self.height, self.width

    @property
    def box(self) -> tuple[int, int, int, int]:
        """(x, y, w, h), as `bbox` of the full mask gives it."""
        return self.x, self.y, self.crop.shape[1], self.crop.shape[0]

    def full(self) -> np.ndarray:
        """The whole frame's bool mask."""
        mask = np.zeros(self.shape, bool)
        mask[self.y : self.y + self.crop.shape[0], self.x : self.x + self.crop.shape[1]] = self.crop
        return mask

    @classmethod
    def of(cls, mask: np.ndarray) -> BoxMask:
        """A full mask's box and pixels."""
        x, y, w, h = bbox(mask)
        return cls(np.ascontiguousarray(mask[y : y + h, x : x + w], dtype=bool), x, y, *mask.shape)

    @classmethod
    def empty(cls, height: int, width: int) -> BoxMask:
        """The mask of no pixels of a `height` x `width` frame: an empty crop at (0, 0)."""
        return cls(np.zeros((0, 0), bool), 0, 0, height, width)

    def tight(self) -> BoxMask:
        """The same mask with its crop cut to the pixels' own box (a crop may have empty rows or columns); a
        mask of no pixels is `empty`, wherever its crop was."""
        x, y, w, h = bbox(self.crop)
        if w == 0:
            return self if (self.crop.shape, self.x, self.y) == ((0, 0), 0, 0) else BoxMask.empty(*self.shape)
        if (h, w) == self.crop.shape:
            return self
        return BoxMask(np.ascontiguousarray(self.crop[y : y + h, x : x + w]), self.x + x, self.y + y, *self.shape)


def _box_runs(mask: BoxMask) -> np.ndarray:
    """The run lengths of the whole frame's mask (pycocotools' order), from the box's columns only."""
    height, width = mask.shape
    h, w = mask.crop.shape
    if h == 0 or w == 0:
        return np.array([height * width], np.int64)
    columns = np.zeros((w, height), np.uint8)  # the box's columns, top to bottom, down the whole frame
    columns[:, mask.y : mask.y + h] = mask.crop.T
    flat = columns.ravel()
    edges = np.concatenate(([0], np.flatnonzero(flat[1:] != flat[:-1]) + 1, [flat.size]))
    runs = np.diff(edges)
    before, after = mask.x * height, (width - mask.x - w) * height  # the whole columns left and right
    runs = np.concatenate(([before], runs)) if flat[0] else np.concatenate(([before + runs[0]], runs[1:]))
    if flat[-1]:
        return np.concatenate((runs, [after])) if after else runs
    runs[-1] += after
    return runs


def _rle_string(runs: np.ndarray) -> str:
    """pycocotools' compressed string of `runs` (its `rleToString`, vectorised): from the fourth run on, each
    is written as its difference from the run two before; 5 bits a character, low bits first, 0x20 marking
    "more", the last character's 0x10 the sign."""
    values = runs.astype(np.int64)
    values[3:] -= runs[1:-2]
    chars, emitted = [], []
    active = np.ones(values.size, bool)
    while active.any():
        low = values & 0x1F
        values >>= 5  # arithmetic: a negative value ends at -1
        more = np.where((low & 0x10) != 0, values != -1, values != 0)
        chars.append(np.where(more, low | 0x20, low) + 48)
        emitted.append(active.copy())
        active &= more
    return np.stack(chars, axis=1)[np.stack(emitted, axis=1)].astype(np.uint8).tobytes().decode("ascii")


def encode_box_rle(mask: BoxMask) -> str:
    """The COCO RLE string of a `BoxMask`, `encode_rle`'s of the whole frame's mask, from its box alone."""
    return _rle_string(_box_runs(mask))


def decode_box_mask(counts: str, height: int, width: int) -> BoxMask:
    """The mask of an RLE string, decoded only over its bounding box's columns (the module docstring)."""
    runs = rle_runs(counts, height, width)
    ends = np.cumsum(runs)
    ones = np.flatnonzero(runs[1::2]) * 2 + 1  # the runs of mask pixels that hold any
    if ones.size == 0:
        return BoxMask.empty(height, width)
    x0 = int(ends[ones[0]] - runs[ones[0]]) // height
    x1 = int(ends[ones[-1]] - 1) // height + 1
    columns = _columns(runs, ends, height, x0, x1)
    rows = np.flatnonzero(columns.any(axis=0))
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    return BoxMask(np.ascontiguousarray(columns[:, y0:y1].T), x0, y0, height, width)


MaskLike = np.ndarray | BoxMask  # a whole-frame bool mask or a box of one (captioners, DAM views, anchors)


def full_mask(mask: MaskLike) -> np.ndarray:
    """A whole-frame mask, from either form."""
    return mask.full() if isinstance(mask, BoxMask) else mask


def box_mask(mask: MaskLike) -> BoxMask:
    """A `BoxMask`, from either form."""
    return mask if isinstance(mask, BoxMask) else BoxMask.of(mask)


def bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the mask's pixels; zeros for an empty mask."""
    # OpenCV's scan of the mask, not np.nonzero: the same box without materialising every pixel's index
    # (0.3 against 6 ms for a 1296x968 mask).
    x, y, w, h = cv2.boundingRect(_bytes(np.ascontiguousarray(mask)))
    return int(x), int(y), int(w), int(h)
