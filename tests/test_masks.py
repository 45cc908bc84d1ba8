"""Masks to COCO RLE and their areas: the same answers as pycocotools' reference path and numpy."""

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from oval.masks import (
    BoxMask,
    CorruptRleError,
    bbox,
    decode_box_mask,
    decode_rle,
    encode_box_rle,
    encode_rle,
    mask_area,
    overlap_area,
    rle_runs,
)


def _masks() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    h, w = 968, 1296  # a ScanNet frame
    yy, xx = np.mgrid[0:h, 0:w]
    disk = (xx - 400) ** 2 + (yy - 300) ** 2 < 180**2
    speckle = rng.random((h, w)) < 0.3  # runs of every length, both values
    return {
        "disk": disk,
        "speckle": speckle,
        "empty": np.zeros((h, w), bool),
        "full": np.ones((h, w), bool),
        "one pixel in a corner": np.pad(np.ones((1, 1), bool), ((h - 1, 0), (w - 1, 0))),
        "one row": np.ones((1, 37), bool),
        "one column": rng.random((41, 1)) < 0.5,
        "a strided view": speckle[::3, 1::2],
        "a transposed view": disk.T,
    }


@pytest.mark.parametrize("name", list(_masks()))
def test_rle_is_pycocotools_reference_encoding_and_decodes_back(name):
    mask = _masks()[name]
    reference = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))["counts"].decode("ascii")
    counts = encode_rle(mask)
    assert counts == reference
    assert np.array_equal(decode_rle(counts, *mask.shape), mask)


@pytest.mark.parametrize("name", list(_masks()))
def test_areas_are_numpys_counts(name):
    masks = _masks()
    mask = masks[name]
    other = np.roll(mask, 5, axis=-1)
    assert mask_area(mask) == int(mask.sum())
    assert overlap_area(mask, other) == int((mask & other).sum())


def test_a_non_bool_mask_counts_its_nonzero_pixels():
    mask = np.zeros((6, 8), np.uint8)
    mask[1:3, 2:5] = 255  # a 0/255 mask, as an image library writes one
    assert mask_area(mask) == 6 and encode_rle(mask) == encode_rle(mask.astype(bool))
    assert bbox(mask) == (2, 1, 3, 2)


def _reference_runs(mask: np.ndarray) -> list[int]:
    """Run lengths down the columns, zeros first (a leading run of 0 when the first pixel is set)."""
    flat = mask.T.ravel().astype(np.int8)
    changes = np.flatnonzero(np.diff(flat)) + 1
    edges = np.concatenate(([0], changes, [flat.size]))
    runs = np.diff(edges).tolist()
    return ([0] + runs if flat.size and flat[0] else runs) if flat.size else []


@pytest.mark.parametrize("name", list(_masks()))
def test_a_mask_decoded_over_its_box_is_the_mask_and_its_box(name):
    mask = _masks()[name]
    counts = encode_rle(mask)
    assert rle_runs(counts, *mask.shape).tolist() == _reference_runs(mask)
    boxed = decode_box_mask(counts, *mask.shape)
    assert boxed.box == bbox(mask) and boxed.shape == mask.shape
    assert boxed.crop.dtype == bool and boxed.crop.flags.c_contiguous
    assert np.array_equal(boxed.full(), mask)
    assert np.array_equal(BoxMask.of(mask).crop, boxed.crop)


def test_random_masks_of_every_small_size_decode_over_their_boxes():
    rng = np.random.default_rng(1)
    for trial in range(400):
        h, w = (int(v) for v in rng.integers(1, 40, 2))
        mask = np.zeros((h, w), bool)
        if trial % 3 == 0:
            mask = rng.random((h, w)) < rng.random()
        elif trial % 3 == 1:
            y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
            mask[y : y + int(rng.integers(1, h + 1)), x : x + int(rng.integers(1, w + 1))] = True
        boxed = decode_box_mask(encode_rle(mask), h, w)
        assert boxed.box == bbox(mask) and np.array_equal(boxed.full(), mask), trial


@pytest.mark.parametrize(
    ("counts", "shape", "problem"),
    [
        ("", (4, 4), "outside pycocotools' alphabet"),
        ("3{1", (4, 4), "outside pycocotools' alphabet"),
        ("08P", (4, 4), "ends inside a value"),  # 'P' (0x20) says a group follows, and none does
        (encode_rle(np.ones((4, 4), bool)), (5, 5), "cover 16 pixels, not the 5x5 mask's"),
        ("04@", (4, 4), "a negative run length"),  # '@' is a last group with the sign bit: -16
    ],
)
def test_an_rle_that_is_not_a_mask_of_its_size_is_refused(counts, shape, problem):
    with pytest.raises(CorruptRleError, match=problem):
        decode_box_mask(counts, *shape)


@pytest.mark.parametrize("name", list(_masks()))
def test_the_rle_of_a_box_is_pycocotools_rle_of_the_whole_mask(name):
    mask = np.ascontiguousarray(_masks()[name])
    boxed = BoxMask.of(mask)
    assert encode_box_rle(boxed) == encode_rle(mask)
    # A loose box (empty rows and columns around the pixels) writes the same string and tightens to the box.
    x0, y0 = max(boxed.x - 3, 0), max(boxed.y - 1, 0)
    loose = BoxMask(np.ascontiguousarray(mask[y0 : boxed.y + boxed.crop.shape[0] + 2, x0:]), x0, y0, *mask.shape)
    assert encode_box_rle(loose) == encode_rle(mask)
    assert loose.tight().box == boxed.box and np.array_equal(loose.tight().crop, boxed.crop)


def test_a_mask_of_no_pixels_tightens_to_the_empty_mask_wherever_its_crop_was():
    empty = BoxMask.empty(48, 64)
    assert (empty.crop.shape, empty.box, empty.shape) == ((0, 0), (0, 0, 0, 0), (48, 64))
    assert empty.tight() is empty
    for crop, x, y in ((np.zeros((0, 0), bool), 5, 7), (np.zeros((0, 9), bool), 5, 7), (np.zeros((3, 4), bool), 2, 1)):
        tight = BoxMask(crop, x, y, 48, 64).tight()
        assert (tight.crop.shape, tight.box) == ((0, 0), (0, 0, 0, 0))
        assert encode_box_rle(tight) == encode_rle(np.zeros((48, 64), bool))


def test_random_boxes_of_every_small_size_write_pycocotools_strings():
    rng = np.random.default_rng(2)
    for trial in range(600):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        mask = rng.random((h, w)) < rng.random() if trial % 2 else np.zeros((h, w), bool)
        if trial % 4 == 0:
            y, x = int(rng.integers(0, h)), int(rng.integers(0, w))
            mask[y : y + int(rng.integers(1, h + 1)), x : x + int(rng.integers(1, w + 1))] = True
        assert encode_box_rle(BoxMask.of(mask)) == encode_rle(mask), trial
