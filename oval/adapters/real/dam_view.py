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
128 px before the floor.

With `steps` (the endpoint's `view_steps`), s is rounded up to the next of 1, 2^(-1/steps), 2^(-2/steps),
...: rounding up keeps both views at least 384 px, and the objects of a frame then fall on a few sizes
instead of one each. Masks sent at one size share one deflate of the frame at that size (`RequestImages`),
so each object after the first re-deflates only the rows its mask touches. Each object's size still depends
on its own mask alone, never on the other objects of its frame. `view_size` and `view_steps` are fields of
the captioner's endpoint (`models.captioner`), and the adapter's identity carries them, so changing either
recomputes descriptions.
"""

from __future__ import annotations

import base64
import concurrent.futures
import math
import threading
from collections import Counter

import cv2
import numpy as np

from oval.adapters.real.png import AlphaPngs, encode_png
from oval.masks import BoxMask, MaskLike, bbox, box_mask, full_mask

MIN_BOX = 48  # DAM's min_box_w / min_box_h for the focal crop
DATA_URL = "data:image/png;base64,"


def focal_crop(mask: MaskLike) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of DAM's focal crop of `mask`, in pixels of the mask's image."""
    x, y, w, h = mask.box if isinstance(mask, BoxMask) else bbox(mask)
    if w == 0 or h == 0:
        return 0, 0, mask.shape[1], mask.shape[0]  # an empty mask: DAM would fail; the whole image is safe
    cx, cy = x + w / 2, y + h / 2
    w, h = max(w, MIN_BOX), max(h, MIN_BOX)
    x0, y0 = int(cx - w / 2), int(cy - h / 2)
    img_h, img_w = mask.shape
    return max(x0 - w, 0), max(y0 - h, 0), min(x0 + 2 * w, img_w), min(y0 + 2 * h, img_h)


def view_scale(mask: MaskLike, view_size: int, steps: int | None = None) -> float:
    """The factor that keeps both of DAM's views at least `view_size` px a side (1.0: send as it is),
    rounded up to the next power of 2^(-1/steps) when `steps` is given."""
    x0, y0, x1, y1 = focal_crop(mask)
    scale = min(1.0, max(view_size / max(x1 - x0, 1), view_size / max(y1 - y0, 1)))
    if steps is None or scale >= 1.0:
        return scale
    # The rung at or above `scale`; the tolerance keeps a scale that is a rung itself on that rung, not
    # one below it (log2 of 2^(-k/steps) may come out a hair above k/steps).
    return 2.0 ** (-math.floor(-math.log2(scale) * steps + 1e-9) / steps)


def view_dims(mask: MaskLike, view_size: int | None, steps: int | None = None) -> tuple[int, int]:
    """(width, height) of the request image for `mask`: the image's own unless `view_scale` is below 1."""
    h, w = mask.shape
    scale = 1.0 if view_size is None else view_scale(mask, view_size, steps)
    if scale >= 1.0:
        return w, h
    return max(1, round(w * scale)), max(1, round(h * scale))


def _view_mask(mask: MaskLike, dims: tuple[int, int]) -> np.ndarray | None:
    """`mask` area-averaged to `dims`, or None when it is too thin to survive the averaging."""
    small = cv2.resize(_alpha(mask), dims, interpolation=cv2.INTER_AREA) >= 128
    return small if small.any() else None


def dam_view(
    image: np.ndarray, mask: MaskLike, view_size: int | None, steps: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The image and (whole-frame) mask to send: downscaled by `view_scale` (area averaging) when that is
    below 1."""
    mask = full_mask(mask)
    dims = view_dims(mask, view_size, steps)
    if dims == (mask.shape[1], mask.shape[0]):
        return image, mask
    small_mask = _view_mask(mask, dims)
    if small_mask is None:  # a mask too thin to survive the averaging: keep every pixel of it
        return image, mask
    return cv2.resize(image, dims, interpolation=cv2.INTER_AREA), small_mask


def _alpha(mask: MaskLike) -> np.ndarray:
    """The whole frame's 0/255 alpha of `mask`."""
    if isinstance(mask, BoxMask):  # zeros, and the box's pixels: no whole-frame bool mask on the way
        alpha = np.zeros(mask.shape, np.uint8)
        h, w = mask.crop.shape
        alpha[mask.y : mask.y + h, mask.x : mask.x + w] = mask.crop.view(np.uint8) * np.uint8(255)
        return alpha
    return mask.view(np.uint8) * np.uint8(255) if mask.dtype == bool else np.where(mask, 255, 0).astype(np.uint8)


def _png_base64(image: np.ndarray, mask: MaskLike) -> str:
    """One request's PNG alone: the image with the mask as its alpha."""
    # OpenCV's SIMD passes: a fourth channel, then the alpha into it (numpy's strided copies took 5x longer).
    rgba = cv2.cvtColor(image, cv2.COLOR_RGB2RGBA)
    cv2.insertChannel(_alpha(mask), rgba, 3)
    return base64.b64encode(encode_png(rgba)).decode("ascii")


class RequestImages:
    """The data URLs of DAM's requests for the masks of one image: the image, downscaled as `dam_view` does,
    with each mask as the alpha channel of a lossless PNG (DAM reads the region from alpha > 0).

    Masks sent at the same size (every small object's at full size; the large ones' whose focal crop is the
    whole frame) share one `AlphaPngs` of the image at that size, which deflates the image once and each
    mask's rows only; a size used once is encoded alone. The shared encoders are dropped when their last
    mask is encoded, so a worker holds those of the images being encoded. `url` may be called from several
    threads."""

    def __init__(
        self, image: np.ndarray, masks: list[MaskLike], view_size: int | None, steps: int | None = None
    ) -> None:
        # Held as given (describe gives boxes, BoxMask): a whole-frame mask is cut to its box only when its
        # request is encoded, so this holds no copies of the caller's masks.
        self.image, self.masks, self.view_size = image, masks, view_size
        self.dims = [view_dims(mask, view_size, steps) for mask in masks]
        self._left = Counter(self.dims)  # masks still to encode at each size
        self._sizes_shared = {dims for dims, n in self._left.items() if n > 1}
        self._shared: dict[tuple[int, int], concurrent.futures.Future[AlphaPngs]] = {}
        self._lock = threading.Lock()

    def url(self, k: int) -> str:
        """The data URL of mask `k`'s request."""
        dims = self.dims[k]
        try:
            return self._url(dims, box_mask(self.masks[k]))
        finally:
            with self._lock:
                self._left[dims] -= 1
                if self._left[dims] == 0:
                    self._shared.pop(dims, None)

    def _url(self, dims: tuple[int, int], mask: BoxMask) -> str:
        full = dims == (mask.width, mask.height)
        if full and dims in self._sizes_shared:  # the common case, every small object: only the box's rows
            # The prefix joins the pieces: adding it after would copy the whole text again (3.7 MB at 1296x968).
            return self._encoder(dims, full).base64(mask.crop, mask.x, mask.y, prefix=DATA_URL)
        if full:
            return DATA_URL + _png_base64(self.image, mask)
        small = _view_mask(mask, dims)
        if small is None:  # too thin to survive the averaging: this one goes at full size, alone
            return DATA_URL + _png_base64(self.image, mask)
        if dims not in self._sizes_shared:
            return DATA_URL + _png_base64(cv2.resize(self.image, dims, interpolation=cv2.INTER_AREA), small)
        return self._encoder(dims, full).base64(small, prefix=DATA_URL)

    def _encoder(self, dims: tuple[int, int], full: bool) -> AlphaPngs:
        """The shared encoder at `dims`, built by the first thread that asks (the others wait for it)."""
        with self._lock:
            future = self._shared.get(dims)
            build = future is None
            if build:
                future = self._shared[dims] = concurrent.futures.Future()
        if build:
            try:
                image = self.image if full else cv2.resize(self.image, dims, interpolation=cv2.INTER_AREA)
                future.set_result(AlphaPngs(image))
            except BaseException as exc:
                future.set_exception(exc)
        return future.result()


def request_image_url(image: np.ndarray, mask: MaskLike, view_size: int | None, steps: int | None = None) -> str:
    """The data URL of one DAM request (`RequestImages` of one mask)."""
    return RequestImages(image, [mask], view_size, steps).url(0)


__all__ = ["MIN_BOX", "RequestImages", "dam_view", "focal_crop", "request_image_url", "view_dims", "view_scale"]
