"""The images sent to the model servers: lossless PNGs that decode to exactly the pixels and mask sent."""

import base64
import io

import numpy as np
from PIL import Image

from oval.adapters.real.chat import png_data_url


def _frame(h: int = 968, w: int = 1296) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)  # ScanNet-size, every byte value


def test_an_rgba_png_decodes_to_the_same_pixels_and_mask_as_pil_reads_it():
    image = _frame()
    mask = np.zeros(image.shape[:2], bool)
    mask[200:700, 300:900] = True
    rgba = np.dstack([image, np.where(mask, 255, 0).astype(np.uint8)])
    url = png_data_url(rgba)
    decoded = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert url.startswith("data:image/png;base64,") and decoded.mode == "RGBA"  # what DAM's server asserts
    assert np.array_equal(np.asarray(decoded), rgba)
