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

`AlphaPngs` encodes one image under many alpha masks (DAM's request per object of a frame). The up filter works
byte by byte, so a row's filtered colour bytes do not depend on its alpha, and a row whose alpha and the row
above's are zero filters to the same bytes under every mask. So the image's rows are deflated once, in bands
of `BAND_ROWS` rows, each band its own IDAT chunk ending byte-aligned (a full flush); an object re-deflates only
the bands its mask's rows touch. PNG lets the zlib stream run over any number of IDAT chunks. Each chunk is
padded with empty stored deflate blocks (5 bytes each) to a multiple of 3 bytes, so the base64 of the file is
the concatenation of the chunks' base64, and the unchanged bands' base64 is kept too. The zlib stream's
Adler-32 is combined from the bands'.
"""

from __future__ import annotations

import base64
import struct

import cv2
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


BAND_ROWS = 16  # rows per separately deflated band: 41 KB at 640x480 RGBA, 83 KB at 1296x968
ZLIB_HEADER = b"\x78\x01"  # deflate, 32 KiB window, "fastest" level hint; no preset dictionary
EMPTY_STORED = b"\x00\x00\x00\xff\xff"  # a non-final stored block of no bytes, from a byte boundary
FINAL_STORED = b"\x01\x00\x00\xff\xff"  # the final block, stored and empty
ADLER_MOD = 65521


def _padded(deflated: bytes) -> bytes:
    """`deflated` (ending at a byte boundary) and empty stored blocks, to a multiple of 3 bytes: 5 bytes each,
    so len % 3 of them (5 * k = -len modulo 3 for k = len modulo 3)."""
    return deflated + EMPTY_STORED * (len(deflated) % 3)


def _deflated(data: np.ndarray) -> bytes:
    """Raw deflate of `data` (Huffman coding only), ending in a full flush: byte-aligned, and the next band
    starts with no history."""
    deflate = zlib_ng.compressobj(1, zlib_ng.DEFLATED, -zlib_ng.MAX_WBITS, 9, zlib_ng.Z_HUFFMAN_ONLY)
    return deflate.compress(data) + deflate.flush(zlib_ng.Z_FULL_FLUSH)


def _adler_combine(first: int, second: int, second_length: int) -> int:
    """Adler-32 of A + B from Adler-32 of A, of B and B's length (zlib's adler32_combine, which Python's zlib
    modules do not expose): a = a1 + a2 - 1 and b = b1 + b2 + len(B) * (a1 - 1), modulo 65521."""
    a1, b1 = first & 0xFFFF, first >> 16
    a2, b2 = second & 0xFFFF, second >> 16
    a = (a1 + a2 - 1) % ADLER_MOD
    b = (b1 + b2 + second_length * (a1 - 1)) % ADLER_MOD
    return (b << 16) | a


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


class AlphaPngs:
    """Lossless RGBA PNGs of one HxWx3 uint8 image, each with its own alpha, as base64 (module docstring).
    Thread-safe after construction: `base64` only reads what the constructor built."""

    def __init__(self, image: np.ndarray, band_rows: int = BAND_ROWS) -> None:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or 0 in image.shape:
            raise ValueError(f"AlphaPngs needs a non-empty HxWx3 uint8 array, got {image.shape} {image.dtype}")
        self.shape = image.shape[:2]
        self.band_rows = band_rows
        rgba = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2RGBA)
        rgba[:, :, 3] = 0
        self.rows = filtered_rows(rgba)  # the filtered rows under an all-zero alpha
        h, w = self.shape
        header = _b64(SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, COLOR_TYPES[4], 0, 0, 0)))
        self.head = header + _b64(_chunk(b"IDAT", ZLIB_HEADER + EMPTY_STORED * 2))  # 33 + 24 bytes
        self.bands: list[str] = []
        self.adlers: list[int] = []
        self.lengths: list[int] = []
        for start in range(0, h, band_rows):
            data = self.rows[start : start + band_rows]
            self.bands.append(_b64(_chunk(b"IDAT", _padded(_deflated(data)))))
            self.adlers.append(zlib_ng.adler32(data))
            self.lengths.append(data.nbytes)

    def base64(self, alpha: np.ndarray, x: int = 0, y: int = 0, prefix: str = "") -> str:
        """The base64 of the PNG of the image with `alpha` (uint8, or bool: 255 where true) and zero alpha
        elsewhere, after `prefix`: `alpha` is the whole frame's (HxW), or a box of it with its top-left pixel
        at (x, y)."""
        h, w = alpha.shape
        if x < 0 or y < 0 or y + h > self.shape[0] or x + w > self.shape[1]:
            raise ValueError(f"alpha of shape {alpha.shape} at ({x}, {y}) for an image of {self.shape}")
        alpha = alpha.view(np.uint8) * np.uint8(255) if alpha.dtype == bool else alpha.astype(np.uint8, copy=False)
        used = np.flatnonzero(alpha.any(axis=1))
        pieces = [prefix, self.head]
        adler = zlib_ng.adler32(b"")
        if used.size == 0:
            first, last = len(self.bands), len(self.bands)
        else:
            # The rows whose filtered alpha can differ from zero: the mask's rows and the one after them.
            top, bottom = y + int(used[0]), min(y + int(used[-1]) + 2, self.shape[0])
            first, last = top // self.band_rows, -(-bottom // self.band_rows)
        for k in range(first):
            pieces.append(self.bands[k])
            adler = _adler_combine(adler, self.adlers[k], self.lengths[k])
        if first < last:
            start, stop = first * self.band_rows, min(last * self.band_rows, self.shape[0])
            data = self.rows[start:stop].copy()
            # The frame's alpha over rows start - 1 .. stop - 1 (the row above the first, for the filter).
            frame = np.zeros((stop - start + 1, self.shape[1]), np.uint8)
            r0, r1 = max(start - 1, y), min(stop, y + h)  # frame rows both there and in `alpha`
            if r0 < r1:
                frame[r0 - start + 1 : r1 - start + 1, x : x + w] = alpha[r0 - y : r1 - y]
            np.subtract(frame[1:], frame[:-1], out=data[:, 4::4])
            pieces.append(_b64(_chunk(b"IDAT", _padded(_deflated(data)))))
            adler = _adler_combine(adler, zlib_ng.adler32(data), data.nbytes)
        for k in range(last, len(self.bands)):
            pieces.append(self.bands[k])
            adler = _adler_combine(adler, self.adlers[k], self.lengths[k])
        pieces.append(_b64(_chunk(b"IDAT", FINAL_STORED + struct.pack(">I", adler))))
        pieces.append(_b64(_chunk(b"IEND", b"")))
        return "".join(pieces)


__all__ = ["BAND_ROWS", "AlphaPngs", "encode_png", "filtered_rows"]
