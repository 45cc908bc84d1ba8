"""What DescribeAnything's vision encoder sees of a request, so a request carries no pixels it throws away.

DAM-3B (prompt mode `full+focal_crop`; `DescribeAnythingModel.crop_image` and `process_image` in
NVlabs/describe-anything) encodes two views of each request: the whole image, and a focal crop, which is
the mask's box, at least 48 px a side, grown to three times its width and height about it and clipped to
the image. Each view is resized to the vision encoder's square input: SigLIP's 384x384, the `size` of
DAM-3B's image processor. Whatever a view has beyond 384 px a side is resampled away on the server.

So OVAL downscales the image and its mask by s = max(384 / crop width, 384 / crop height), capped at 1,
before encoding. Both views keep at least 384 px a side, so DAM sees what it would have seen, up to
resampling. A large object's request shrinks up to 6x at 1296x968; a small object's stays full size. The
48-px floor gives the same crop after scaling: when s < 1 the crop is over 384 px, so the box was over
128 px before the floor. `view_size` is a field of the captioner's endpoint (`models.captioner`), and the
adapter's identity carries it, so changing it recomputes descriptions.
"""

from __future__ import annotations

import cv2
import numpy as np

MIN_BOX = 48  # DAM's min_box_w / min_box_h for the focal crop


def focal_crop(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of DAM's focal crop of `mask`, in pixels of the mask's image."""
    x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
    if w == 0 or h == 0:
        return 0, 0, mask.shape[1], mask.shape[0]  # an empty mask: DAM would fail; the whole image is safe
    cx, cy = x + w / 2, y + h / 2
    w, h = max(w, MIN_BOX), max(h, MIN_BOX)
    x0, y0 = int(cx - w / 2), int(cy - h / 2)
    img_h, img_w = mask.shape
    return max(x0 - w, 0), max(y0 - h, 0), min(x0 + 2 * w, img_w), min(y0 + 2 * h, img_h)


def view_scale(mask: np.ndarray, view_size: int) -> float:
    """The factor that keeps both of DAM's views at least `view_size` px a side (1.0: send as it is)."""
    x0, y0, x1, y1 = focal_crop(mask)
    return min(1.0, max(view_size / max(x1 - x0, 1), view_size / max(y1 - y0, 1)))


def dam_view(image: np.ndarray, mask: np.ndarray, view_size: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The image and mask to send: downscaled by `view_scale` (area averaging) when that is below 1."""
    if view_size is None:
        return image, mask
    scale = view_scale(mask, view_size)
    if scale >= 1.0:
        return image, mask
    h, w = mask.shape
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    small_mask = cv2.resize(mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA) >= 128
    if not small_mask.any():  # a mask too thin to survive the averaging: keep every pixel of it
        return image, mask
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), small_mask


def request_image_url(image: np.ndarray, mask: np.ndarray, view_size: int | None) -> str:
    """The data URL of one DAM request: the (downscaled) image with its mask as the alpha channel, a
    lossless PNG (DAM reads the region from alpha > 0)."""
    from oval.adapters.real.chat import png_data_url

    image, mask = dam_view(image, mask, view_size)
    alpha = mask.view(np.uint8) * 255 if mask.dtype == bool else np.where(mask, 255, 0).astype(np.uint8)
    # OpenCV's SIMD passes: a fourth channel, then the alpha into it (numpy's strided copies took 5x longer).
    rgba = cv2.cvtColor(image, cv2.COLOR_RGB2RGBA)
    cv2.insertChannel(alpha, rgba, 3)
    return png_data_url(rgba)


__all__ = ["MIN_BOX", "dam_view", "focal_crop", "request_image_url", "view_scale"]
