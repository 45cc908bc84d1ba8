"""The PNG encoders of model requests: lossless for any decoder, a valid container, bad arrays refused; one
image under many alphas re-deflates only the bands a mask touches."""

import base64
import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from oval.adapters.real.png import BAND_ROWS, AlphaPngs, encode_png, filtered_rows
from oval.masks import bbox


def _noise(h: int, w: int, channels: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, channels), dtype=np.uint8)  # every byte value


def _chunks(png: bytes) -> list[tuple[bytes, bytes]]:
    """(type, data) of every chunk, each CRC checked with the standard library's zlib."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = [], 8
    while at < len(png):
        (length,) = struct.unpack(">I", png[at : at + 4])
        kind, data = png[at + 4 : at + 8], png[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", png[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + data), kind
        chunks.append((kind, data))
        at += 12 + length
    return chunks


@pytest.mark.parametrize("shape", [(968, 1296, 4), (480, 640, 3), (17, 31, 4), (1, 1, 3), (1, 9, 4), (9, 1, 4)])
def test_pil_and_opencv_decode_exactly_the_pixels_encoded(shape):
    image = _noise(*shape)
    png = encode_png(image)
    decoded = Image.open(io.BytesIO(png))
    assert decoded.mode == ("RGBA" if shape[2] == 4 else "RGB")  # DAM's server asserts RGBA
    assert np.array_equal(np.asarray(decoded), image)
    order = cv2.COLOR_BGRA2RGBA if shape[2] == 4 else cv2.COLOR_BGR2RGB
    by_opencv = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(cv2.cvtColor(by_opencv.reshape(shape), order).reshape(shape), image)


def test_the_container_is_ihdr_one_idat_iend_with_the_up_filtered_rows():
    image = _noise(5, 7, 4)
    chunks = _chunks(encode_png(image))
    assert [kind for kind, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    assert struct.unpack(">IIBBBBB", chunks[0][1]) == (7, 5, 8, 6, 0, 0, 0)  # 8-bit RGBA, no interlace
    rows = np.frombuffer(zlib.decompress(chunks[1][1]), np.uint8).reshape(5, 1 + 7 * 4)
    assert (rows[:, 0] == 2).all()  # the "up" filter on every row
    flat = image.reshape(5, -1).astype(int)
    assert np.array_equal(rows[0, 1:], flat[0])
    assert np.array_equal(rows[1:, 1:], (flat[1:] - flat[:-1]) % 256)
    assert np.array_equal(filtered_rows(image), rows)


def test_a_photo_like_frame_is_compressed_and_a_view_of_an_array_is_encoded_as_its_pixels():
    h, w = 968, 1296
    yy, xx = np.mgrid[0:h, 0:w]
    frame = np.dstack([xx * 255 // w, yy * 255 // h, (xx + yy) * 255 // (w + h), np.full((h, w), 255)])
    frame = frame.astype(np.uint8)
    assert len(encode_png(frame)) < frame.nbytes / 2
    strided = frame[::2, ::3]  # not contiguous: encoded as the pixels it shows
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(encode_png(strided)))), strided)


@pytest.mark.parametrize(
    ("array", "shown"),
    [
        (np.zeros((4, 4), np.uint8), r"\(4, 4\) uint8"),
        (np.zeros((4, 4, 2), np.uint8), r"\(4, 4, 2\) uint8"),
        (np.zeros((4, 4, 3), np.float32), r"\(4, 4, 3\) float32"),
        (np.zeros((0, 4, 3), np.uint8), r"\(0, 4, 3\) uint8"),
    ],
)
def test_arrays_that_are_not_an_image_are_refused_with_their_shape(array, shown):
    with pytest.raises(ValueError, match="needs a non-empty HxWx3 or HxWx4 uint8 array, got " + shown):
        encode_png(array)


def _photo(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Gradients, edges and sensor noise: what a camera frame's filtered rows look like."""
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.dstack([xx * 255 // w, yy * 255 // h, ((xx // 37 + yy // 23) % 2) * 180 + 30])
    noise = np.random.default_rng(seed).integers(-10, 11, base.shape)
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def _alphas(h: int, w: int) -> dict[str, np.ndarray]:
    """Masks at every place a band boundary can go wrong, and a soft (not 0/255) alpha."""

    def box(y0: int, y1: int) -> np.ndarray:  # rows y0..y1-1 (clipped to the image), columns 3..8
        mask = np.zeros((h, w), bool)
        mask[y0:y1, 3:9] = True
        return mask

    soft = np.zeros((h, w), np.uint8)
    soft[h // 3 : h // 2] = np.arange(w, dtype=np.uint8)
    return {
        "empty": np.zeros((h, w), bool),
        "whole": np.ones((h, w), bool),
        "first row": box(0, 1),
        "last row": box(h - 1, h),
        "ends at a band's last row": box(3, BAND_ROWS),
        "starts at a band's first row": box(BAND_ROWS, BAND_ROWS + 2),
        "across bands": box(BAND_ROWS - 1, 3 * BAND_ROWS + 1),
        "two far parts": box(2, 4) | box(h - 3, h - 1),
        "soft": soft,
    }


@pytest.mark.parametrize("shape", [(480, 640), (97, 31), (BAND_ROWS, 8), (5, 12)], ids=str)
def test_each_alpha_decodes_to_the_image_with_that_alpha_in_pil_opencv_and_zlib(shape):
    """Every mask's PNG is the image with exactly that alpha for PIL and OpenCV, its chunks' CRCs hold, and
    zlib (which checks the Adler-32 combined from the bands') inflates its IDATs to the up-filtered rows."""
    h, w = shape
    image = _photo(h, w)
    pngs = AlphaPngs(image)
    for name, mask in _alphas(h, w).items():
        alpha = mask.view(np.uint8) * np.uint8(255) if mask.dtype == bool else mask
        expected = np.dstack([image, alpha])
        text = pngs.base64(mask)
        png = base64.b64decode(text, validate=True)
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(png))), expected), name
        by_opencv = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(cv2.cvtColor(by_opencv, cv2.COLOR_BGRA2RGBA), expected), name
        chunks = _chunks(png)
        assert [k for k, _ in chunks[:2]] == [b"IHDR", b"IDAT"] and chunks[-1] == (b"IEND", b""), name
        idat = b"".join(data for kind, data in chunks if kind == b"IDAT")
        assert zlib.decompress(idat) == filtered_rows(expected).tobytes(), name
        # The same alpha given as its box (as describe holds masks), or as a box with a zero margin around it.
        x, y, bw, bh = bbox(mask)
        assert pngs.base64(mask[y : y + bh, x : x + bw], x, y, prefix="data:,") == "data:," + text, name
        x0, y0 = max(x - 2, 0), max(y - 1, 0)
        assert pngs.base64(mask[y0 : y + bh + 3, x0 : x + bw + 1], x0, y0) == text, name


def test_a_mask_re_deflates_only_the_bands_its_rows_touch():
    """A mask in rows 20-30 of 480 changes the base64 of the bands holding rows 20..31 (its last row's
    successor filters against it) and leaves the others' text as the all-zero alpha's."""
    h, w = 480, 640
    pngs = AlphaPngs(_photo(h, w))
    mask = np.zeros((h, w), bool)
    mask[20:31, 100:200] = True
    blank, text = pngs.base64(np.zeros((h, w), bool)), pngs.base64(mask)
    first, last = 20 // BAND_ROWS, 31 // BAND_ROWS  # the bands holding rows 20 and 31
    assert text.startswith(pngs.head + "".join(pngs.bands[:first]))
    kept = "".join(pngs.bands[last + 1 :])
    assert kept and kept in text and blank.count(kept) == 1
    assert len(pngs.bands) == -(-h // BAND_ROWS)


def test_alpha_pngs_refuse_what_is_not_an_rgb_image_or_its_alpha():
    with pytest.raises(ValueError, match=r"needs a non-empty HxWx3 uint8 array, got \(4, 4, 4\) uint8"):
        AlphaPngs(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"alpha of shape \(4, 5\) at \(0, 0\) for an image of \(4, 4\)"):
        AlphaPngs(np.zeros((4, 4, 3), np.uint8)).base64(np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match=r"alpha of shape \(2, 2\) at \(3, 0\) for an image of \(4, 4\)"):
        AlphaPngs(np.zeros((4, 4, 3), np.uint8)).base64(np.ones((2, 2), bool), 3, 0)
