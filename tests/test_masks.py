"""Masks to COCO RLE and their areas: the same answers as pycocotools' reference path and numpy."""

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from oval.masks import bbox, decode_rle, encode_rle, mask_area, overlap_area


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
