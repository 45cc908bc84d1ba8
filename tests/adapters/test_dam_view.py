"""DAM's request image downscaled to what its vision encoder takes in, checked against DAM's own two views;
the masks of one image encoded together give each mask's own request image."""

import base64
import concurrent.futures
import io

import cv2
import numpy as np
import pytest
from PIL import Image

from oval.adapters.real.dam_view import RequestImages, dam_view, focal_crop, view_dims, view_scale
from oval.adapters.real.language import DamCaptioner
from oval.config import CaptionerEndpointConfig, EndpointConfig, RetryConfig
from oval.masks import BoxMask, box_mask

from .loopback import Loopback, chat_answer, image_of

W, H = 1296, 968  # a ScanNet frame


def _frame(seed: int = 0) -> np.ndarray:
    """Photo-like: smooth gradients, edges and sensor noise (flat colour would hide resampling errors)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.dstack([xx * 255 // W, yy * 255 // H, ((xx // 97 + yy // 61) % 2) * 180 + 30])
    return np.clip(base + rng.integers(-10, 11, base.shape), 0, 255).astype(np.uint8)


def _disk(cx: int, cy: int, r: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W]
    return (xx - cx) ** 2 + (yy - cy) ** 2 < r**2


def _dam_views(image: np.ndarray, mask: np.ndarray, size: int = 384) -> list[np.ndarray]:
    """DAM's `full+focal_crop` input as its server computes it from a request: the whole image and the
    focal crop, each resized (bicubic, as SigLIP's processor does) to size x size, with the mask as a 4th
    channel."""
    x0, y0, x1, y1 = focal_crop(mask)
    views = []
    for img, m in ((image, mask), (image[y0:y1, x0:x1], mask[y0:y1, x0:x1])):
        rgb = np.asarray(Image.fromarray(img).resize((size, size), Image.BICUBIC), np.float32)
        alpha = np.asarray(Image.fromarray(m.astype(np.uint8) * 255).resize((size, size), Image.BICUBIC), np.float32)
        views.append(np.dstack([rgb, alpha]))
    return views


def test_the_focal_crop_is_three_boxes_wide_with_a_48_px_floor_clipped_to_the_image():
    mask = np.zeros((H, W), bool)
    mask[400:500, 600:700] = True  # a 100 px box: the crop spans it and one box on each side
    assert focal_crop(mask) == (500, 300, 800, 600)
    tiny = np.zeros((H, W), bool)
    tiny[10:20, 10:20] = True  # 10 px: the box grows to 48 about its centre, then clips at the corner
    assert focal_crop(tiny) == (0, 0, 87, 87)
    assert view_scale(mask, 384) == 1.0 and view_scale(tiny, 384) == 1.0  # under 384 px: full resolution


@pytest.mark.parametrize(
    ("mask", "shrinks"),
    [(_disk(640, 480, 400), True), (_disk(300, 300, 150), True), (_disk(900, 600, 40), False)],
    ids=["large", "medium", "small"],
)
def test_dam_sees_the_same_views_from_the_downscaled_request(mask, shrinks):
    """Both views DAM's encoder takes in, computed from the downscaled request, match the ones computed from
    the full-resolution frame: the focal crop lands within one sent pixel of DAM's full-resolution crop
    (DAM's own int() rounding moves it as much), and the views differ by under 1% of the range once
    smoothed by one encoder pixel (what is left is a sub-pixel shift of the sensor noise). A large object's
    request is several times smaller."""
    image = _frame()
    small, small_mask = dam_view(image, mask, 384)
    assert (small.shape[0] < H) == shrinks and small.shape[:2] == small_mask.shape
    scale = small.shape[1] / W
    sent_crop = focal_crop(small_mask)
    assert min(sent_crop[2] - sent_crop[0], sent_crop[3] - sent_crop[1]) >= 384 or not shrinks
    for full_edge, sent_edge in zip(focal_crop(mask), sent_crop, strict=True):
        assert abs(full_edge - sent_edge / scale) <= 1 / scale + 1
    smooth = lambda view: cv2.GaussianBlur(view, (0, 0), 1.0)  # noqa: E731
    for full_view, sent_view in zip(_dam_views(image, mask), _dam_views(small, small_mask), strict=True):
        assert np.abs(smooth(full_view) - smooth(sent_view)).mean() < 2.55
    if shrinks:
        assert small.size * 3 < image.size


def test_the_captioner_sends_the_downscaled_view_and_its_identity_says_so():
    image, large, small = _frame(), _disk(640, 480, 400), _disk(900, 600, 40)
    sent = []

    def answer(path, req, headers):
        sent.append(image_of(req)[1].shape)
        return chat_answer("A grey region of the wall.")

    retry = RetryConfig(max_attempts=1)
    with Loopback(answer) as server:
        dam = DamCaptioner(CaptionerEndpointConfig(base_url=server.url, model="m"), retry)
        dam.describe(image, [large, small])
        full = DamCaptioner(CaptionerEndpointConfig(base_url=server.url, model="m", view_size=None), retry)
        full.describe(image, [large])
    # The large disk's crop is the whole frame: 384 / 968 = 0.397, rounded up to 2^(-5/4) = 0.420 by the
    # default view_steps (4): 545 x 407, not the 514 x 384 of its own factor.
    assert sorted(sent[:2]) == sorted([(407, 545, 4), (H, W, 4)]) and sent[2] == (H, W, 4)
    assert dam.identity()["view_size"] == 384 and dam.identity()["view_steps"] == 4
    assert "view_size" not in full.identity() and "view_steps" not in full.identity()
    # A plain endpoint (a models file written before view_size) keeps full resolution and its identity.
    plain = DamCaptioner(EndpointConfig(base_url=server.url, model="m"), retry)
    assert plain.identity() == full.identity()


def test_the_masks_of_one_image_share_its_encoding_and_each_gets_its_own_request_image(monkeypatch):
    """Small objects (sent at full size), two large ones whose focal crop is the whole frame (one downscaled
    size), a medium one (a size of its own) and a 1-px line too thin to survive the downscaling (sent at
    full size alone): from four threads at once, each URL decodes to exactly `dam_view`'s image with the
    mask as alpha, and no shared encoder is left once all are encoded."""
    image = _frame()
    line = np.zeros((H, W), bool)
    line[np.arange(H), np.arange(H) * W // H] = True
    masks = [_disk(100, 100, 20), _disk(900, 600, 40), _disk(1200, 900, 10)]  # full size
    masks += [_disk(640, 480, 400), _disk(600, 500, 450)]  # the whole frame's crop
    masks += [_disk(300, 300, 150), line]
    sizes = [view_dims(m, 384) for m in masks]
    assert sizes[:3] == [(W, H)] * 3 and sizes[3] == sizes[4] != sizes[5] and sizes[6] == sizes[3]
    import oval.adapters.real.dam_view as dam_view_module

    built = []

    class Counted(dam_view_module.AlphaPngs):
        def __init__(self, image: np.ndarray) -> None:
            built.append(image.shape)
            super().__init__(image)

    monkeypatch.setattr(dam_view_module, "AlphaPngs", Counted)
    images = RequestImages(image, masks, 384)
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        urls = list(pool.map(images.url, range(len(masks))))
    assert sorted(built) == sorted([(H, W, 3), (sizes[3][1], sizes[3][0], 3)])  # one per shared size
    assert not images._shared
    for mask, url in zip(masks, urls, strict=True):
        sent, sent_mask = dam_view(image, mask, 384)
        assert url.startswith("data:image/png;base64,")
        png = base64.b64decode(url.removeprefix("data:image/png;base64,"), validate=True)
        expected = np.dstack([sent, sent_mask.astype(np.uint8) * 255])
        assert np.array_equal(np.asarray(Image.open(io.BytesIO(png))), expected)
    assert dam_view(image, line, 384)[0] is image  # the line really went at full size
    # Masks given as their boxes (as the describe stage reads them) give the same requests, byte for byte.
    boxed = RequestImages(image, [BoxMask.of(m) for m in masks], 384)
    assert [boxed.url(k) for k in range(len(masks))] == urls


@pytest.mark.parametrize("steps", [1, 2, 4, 8])
def test_a_rounded_downscale_is_the_rung_at_or_above_the_objects_own(steps):
    """Every scale is 1 or a power of 2^(-1/steps), at least the object's own factor and under one rung above
    it, so both of DAM's views still get at least 384 px; a factor that is a rung itself stays on it."""
    rng = np.random.default_rng(steps)
    for _ in range(200):
        cx, cy, r = int(rng.integers(0, W)), int(rng.integers(0, H)), int(rng.integers(5, 700))
        mask = box_mask(_disk(cx, cy, r))
        own, rounded = view_scale(mask, 384), view_scale(mask, 384, steps)
        if own == 1.0:
            assert rounded == 1.0
            continue
        k = round(-np.log2(rounded) * steps)
        assert rounded == pytest.approx(2.0 ** (-k / steps), abs=1e-12)
        assert own <= rounded < own * 2 ** (1 / steps) + 1e-12
        x0, y0, x1, y1 = focal_crop(mask)
        assert max((x1 - x0) * rounded, (y1 - y0) * rounded) >= 384 - 1e-6
    # A 256-px box: its crop is 768 px, so its own factor is 0.5 exactly, a rung for every `steps`; it stays.
    on_rung = np.zeros((H, W), bool)
    on_rung[300:556, 400:656] = True
    assert view_scale(on_rung, 384) == 0.5 and view_scale(on_rung, 384, steps) == 0.5


def test_rounded_downscales_put_the_objects_of_a_frame_on_fewer_sizes():
    """Objects whose own factors are close share one size once rounded (one deflate of the frame for them);
    each object's size is its own mask's, whatever else its frame holds."""
    masks = [_disk(640, 480, r) for r in (100, 110, 120, 130, 140)]  # own factors 0.643 .. 0.459
    own = {view_dims(m, 384) for m in masks}
    rounded = [view_dims(m, 384, 4) for m in masks]  # 2^(-2/4), then 2^(-3/4) and 2^(-4/4) twice each
    assert len(own) == 5 and rounded == [(916, 684), (771, 576), (771, 576), (648, 484), (648, 484)]
    assert RequestImages(_frame(), masks, 384, 4).dims == rounded
    assert RequestImages(_frame(), masks[2:3], 384, 4).dims == rounded[2:3]
