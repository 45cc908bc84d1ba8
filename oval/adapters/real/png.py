"""The lossless PNGs OVAL sends to model servers (DAM's RGBA request image), encoded for CPU, not for size.

DAM reads its region from the PNG's alpha, so the image must be lossless; any PNG decoder reads it. What costs
CPU in a PNG is choosing filters and compressing. OpenCV's encoder (libpng with its bundled zlib) took 11-12
ms per 640x480 RGBA frame with zlib level 1, Huffman coding only and one fixed filter; PIL's level 1 took 42.
Here every row uses PNG's "up" filter, computed by numpy in one pass, and the filtered rows are deflated with
Huffman coding only by zlib-ng (zlib's SIMD successor, `zlib-ng` on PyPI): about 5 ms at 640x480 and 21 at
1296x968, for 3% more bytes than OpenCV's (`make bench` part `encode` measures all three side by side). numpy
and zlib-ng release the GIL, so the adapter's encode threads run in parallel (two threads encode 1296x968
frames 1.6x as fast as one on this 2-core machine). LZ77 matching (any zlib level's default strategy) costs
2-4x the CPU and saves little on camera frames, whose noise leaves few repeated strings.

The container is the PNG specification's minimum: the signature, IHDR, one IDAT and IEND, each chunk with its
CRC-32; 8 bits per channel, no interlacing.
"""

from __future__ import annotations

import struct

import numpy as np
from zlib_ng import zlib_ng

SIGNATURE = b"\x89PNG\r\n\x1a\n"
COLOR_TYPES = {3: 2, 4: 6}  # channels -> PNG colour type (truecolour, truecolour with alpha)
FILTER_UP = 2  # each byte minus the byte above it (the row above the first is zeros)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib_ng.crc32(data, zlib_ng.crc32(kind)))


def filtered_rows(image: np.ndarray) -> np.ndarray:
    """PNG's scanlines of an HxWxC uint8 array: each row's filter byte (up), then the row filtered."""
    h = image.shape[0]
    rows = image.reshape(h, -1)
    out = np.empty((h, rows.shape[1] + 1), np.uint8)
    out[:, 0] = FILTER_UP
    out[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=out[1:, 1:])  # uint8 arithmetic wraps modulo 256, as PNG's does
    return out


def encode_png(image: np.ndarray) -> bytes:
    """A lossless PNG of an HxWx3 (RGB) or HxWx4 (RGBA) uint8 array."""
    if image.ndim != 3 or image.shape[2] not in COLOR_TYPES or image.dtype != np.uint8 or 0 in image.shape:
        raise ValueError(f"encode_png needs a non-empty HxWx3 or HxWx4 uint8 array, got {image.shape} {image.dtype}")
    h, w, channels = image.shape
    deflate = zlib_ng.compressobj(1, zlib_ng.DEFLATED, zlib_ng.MAX_WBITS, 9, zlib_ng.Z_HUFFMAN_ONLY)
    idat = deflate.compress(filtered_rows(np.ascontiguousarray(image))) + deflate.flush()
    header = struct.pack(">IIBBBBB", w, h, 8, COLOR_TYPES[channels], 0, 0, 0)
    return SIGNATURE + _chunk(b"IHDR", header) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


__all__ = ["encode_png", "filtered_rows"]
