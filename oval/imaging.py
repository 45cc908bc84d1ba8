"""Decoding images into upright RGB arrays, with every failure a clear, typed error.

Pillow is used instead of cv2.imread because it exposes the source mode (16-bit, CMYK, palette, alpha) and
EXIF orientation explicitly; `load()` is forced because a truncated JPEG passes `open()` and `verify()`.
"""

from __future__ import annotations

import io
import os
import warnings

import numpy as np
from PIL import Image, ImageFile, ImageOps

ImageFile.LOAD_TRUNCATED_IMAGES = False

MAX_PIXELS = 100_000_000  # far beyond any camera frame in the paper's datasets; larger is a decompression bomb
Image.MAX_IMAGE_PIXELS = MAX_PIXELS  # Pillow's own guard (warns above, raises above twice this) on the same cap
MAX_BYTES = 200 * 1024 * 1024
SUPPORTED_FORMATS = frozenset({"JPEG", "PNG", "BMP", "TIFF", "WEBP"})


class ImageDecodeError(Exception):
    """An image that cannot be labeled; `kind` is stored in the errors table."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def _to_rgb(img: Image.Image) -> np.ndarray:
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        # 16-bit: scale by the actual range; convert("RGB") would clip everything above 255 to white.
        arr = np.asarray(img, dtype=np.float64)
        hi = float(arr.max()) if arr.size else 0.0
        scaled = np.zeros(arr.shape, np.uint8) if hi <= 0 else np.clip(arr * (255.0 / max(hi, 255.0)), 0, 255)
        gray = scaled.astype(np.uint8)
        return np.stack([gray] * 3, axis=-1)
    if mode in ("RGBA", "LA", "PA") or (mode == "P" and "transparency" in img.info):
        # Composite over mid-grey: a plain convert turns transparent pixels black.
        rgba = img.convert("RGBA")
        background = Image.new("RGBA", rgba.size, (128, 128, 128, 255))
        return np.asarray(Image.alpha_composite(background, rgba).convert("RGB"))
    # np.asarray copies the pixels out of Pillow once; convert() would copy them first even to the same mode.
    return np.asarray(img if mode == "RGB" else img.convert("RGB"))


def decode_image(data: bytes, name: str) -> np.ndarray:
    """Decode bytes into an upright HxWx3 uint8 RGB array, or raise ImageDecodeError naming `name`."""
    if len(data) == 0:
        raise ImageDecodeError("empty", f"{name}: file is empty (0 bytes)")
    if len(data) > MAX_BYTES:
        raise ImageDecodeError("too_large", f"{name}: {len(data)} bytes exceeds the {MAX_BYTES}-byte cap")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data))
            if img.format not in SUPPORTED_FORMATS:
                raise ImageDecodeError("unsupported_format", f"{name}: format {img.format} is not supported")
            if img.width * img.height > MAX_PIXELS:
                raise ImageDecodeError(
                    "decompression_bomb", f"{name}: {img.width}x{img.height} pixels exceeds the {MAX_PIXELS} cap"
                )
            img.load()
            # In place: without an orientation tag, exif_transpose would return a copy of every frame.
            ImageOps.exif_transpose(img, in_place=True)
            rgb = _to_rgb(img)
            rgb.flags.writeable = False  # stages that share a decoded frame (resources.fuse) cannot change it
            return rgb
    except ImageDecodeError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as exc:
        raise ImageDecodeError("decompression_bomb", f"{name}: over the {MAX_PIXELS}-pixel cap ({exc})") from exc
    except Image.UnidentifiedImageError as exc:
        raise ImageDecodeError("not_an_image", f"{name}: not a decodable image") from exc
    except (OSError, ValueError, SyntaxError) as exc:
        raise ImageDecodeError("corrupt", f"{name}: {exc}") from exc


def read_image(root: str, rel_path: str, offset: int | None = None, length: int | None = None) -> np.ndarray:
    """Decode `root/rel_path` (or `length` bytes at `offset` inside it, a frame of a container file).

    `root` may be a local path or a URI (s3://..., file://...) read through pyarrow's filesystems.
    """
    name = rel_path if offset is None else f"{rel_path}@{offset}"
    if length is not None and length > MAX_BYTES:
        raise ImageDecodeError("too_large", f"{name}: {length} bytes exceeds the {MAX_BYTES}-byte cap")
    try:
        if "://" in root:
            from oval.datasets.storage import DataRoot

            data = DataRoot.open(root).read_bytes(rel_path, offset, length, limit=MAX_BYTES + 1)
        else:
            with open(os.path.join(root, rel_path), "rb") as f:
                if offset is not None:
                    f.seek(offset)
                data = f.read(MAX_BYTES + 1 if length is None else length)
    except FileNotFoundError as exc:
        path = os.path.join(root, rel_path)
        if "://" not in root and os.path.islink(path):  # listed because a dataset's listing keeps broken links
            raise ImageDecodeError(
                "unreadable", f"{name}: a link to {os.readlink(path)}, which does not exist"
            ) from exc
        # A manifest written by hand or exported from a spreadsheet may carry a space around a path.
        spaced = "; the path has a space at its start or end" if rel_path != rel_path.strip() else ""
        raise ImageDecodeError("unreadable", f"{name}: {exc.strerror or exc}{spaced}") from exc
    except OSError as exc:
        raise ImageDecodeError("unreadable", f"{name}: {exc.strerror or exc}") from exc
    if length is not None and len(data) != length:
        raise ImageDecodeError("corrupt", f"{name}: container ends after {len(data)} of {length} bytes")
    return decode_image(data, name)
