"""The PNG encoder of model requests: lossless for any decoder, a valid container, bad arrays refused."""

import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from oval.adapters.real.png import encode_png, filtered_rows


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
