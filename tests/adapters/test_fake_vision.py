"""The fakes' pixel measurements over a mask's box: the same answers as over the whole frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bench.common import photo_frame
from oval.adapters.fake.detector import FakeDetector
from oval.adapters.fake.vision import category_scores, features, grow_box, grow_region, quantize
from oval.masks import BoxMask


def _reference_detections(detector: FakeDetector, image: np.ndarray) -> list[tuple[float, str, np.ndarray]]:
    """The fake detector as it was written first: a whole-frame mask per blob, measured over the frame."""
    labels = quantize(image)
    h, w = labels.shape
    found = []
    for colour in np.unique(labels):
        n, comp, stats, _ = cv2.connectedComponentsWithStats((labels == colour).astype(np.uint8), connectivity=4)
        for k in range(1, n):
            area = int(stats[k, cv2.CC_STAT_AREA])
            if area < detector.min_area or area > detector.max_area_fraction * h * w:
                continue
            mask = comp == k
            extent = area / float(stats[k, cv2.CC_STAT_WIDTH] * stats[k, cv2.CC_STAT_HEIGHT])
            score = float(np.clip(0.4 + 0.5 * extent + 0.1 * min(1.0, area / 20000), 0.0, 1.0))
            label = category_scores(features(image, mask))[0][1]
            found.append((score, int(stats[k, cv2.CC_STAT_TOP]), int(stats[k, cv2.CC_STAT_LEFT]), mask, label))
    found.sort(key=lambda t: (-t[0], t[1], t[2]))
    return [(s, lab, m) for s, _, _, m, lab in found]


@pytest.mark.parametrize("which", ["demo", "photo"])
def test_the_fake_detector_gives_the_whole_frame_answers_as_boxes(which, demo_images):
    # The demo's flat-coloured scene, and a 1296x968 photo-like frame whose noise makes hundreds of blobs.
    image = demo_images[0] if which == "demo" else photo_frame(1296, 968, seed=3)
    detector = FakeDetector()
    ours = detector.detect([image])[0]
    expected = _reference_detections(detector, image)
    assert len(ours) == len(expected) >= (5 if which == "demo" else 100)
    for det, (score, label, mask) in zip(ours, expected, strict=True):
        assert isinstance(det.mask, BoxMask) and det.mask.tight() is det.mask  # a tight box, no whole frame
        assert (det.score, det.label) == (score, label)
        assert np.array_equal(det.mask.full(), mask)


def test_features_over_a_box_equal_those_over_the_frame(demo_images):
    image = demo_images[1]
    h, w = image.shape[:2]
    masks = []
    for x0, y0, x1, y1 in ((0, 0, 50, 40), (w - 30, h - 70, w, h), (200, 100, 330, 260)):  # corners, middle
        m = np.zeros((h, w), bool)
        m[y0:y1, x0:x1] = True
        masks.append(m)
    disk = np.zeros((h, w), np.uint8)
    cv2.circle(disk, (w - 1, h // 2), 60, 1, -1)  # a disk cut by the frame's right edge
    masks.append(disk.astype(bool))
    for mask in masks:
        assert features(image, BoxMask.of(mask)) == features(image, mask)
        # A loose box (empty rows and columns around the pixels) measures the same.
        x, y, bw, bh = BoxMask.of(mask).box
        x0, y0, x1, y1 = max(x - 5, 0), max(y - 5, 0), min(x + bw + 5, w), min(y + bh + 5, h)
        loose = BoxMask(np.ascontiguousarray(mask[y0:y1, x0:x1]), x0, y0, h, w)
        assert features(image, loose) == features(image, mask)


def test_grow_box_is_grow_region_inside_its_box(demo_images):
    image = demo_images[2]
    h, w = image.shape[:2]
    for x, y in ((0, 0), (w - 1, h - 1), (w // 2, h // 2), (100, 400)):
        box = grow_box(image, x, y, 14)
        region = grow_region(image, x, y, 14)
        assert box.tight() is box and np.array_equal(box.full(), region)
