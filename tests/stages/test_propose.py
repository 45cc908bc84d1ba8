import numpy as np

from oval.imaging import ImageDecodeError
from oval.masks import BoxMask, decode_rle
from oval.stages import ProposeStage
from tests.stages.helpers import batch, make_stage


def test_dense_finds_clearly_more_objects_than_sparse(demo_images):
    sparse = make_stage(ProposeStage, proposer="sparse").process(batch(demo_images))
    dense = make_stage(ProposeStage, proposer="dense").process(batch(demo_images))
    n_sparse, n_dense = len(sparse.rows), len(dense.rows)
    assert n_sparse >= 3 * len(demo_images)
    assert n_dense >= 2 * n_sparse


def test_dense_respects_the_budget_and_masks_do_not_overlap(demo_images):
    result = make_stage(ProposeStage, proposer="dense", propose={"dense_budget": 5}).process(batch(demo_images[:2]))
    per_image = {}
    for row in result.rows:
        per_image.setdefault(row["image_id"], []).append(decode_rle(row["mask_rle"], row["height"], row["width"]))
    assert all(len(masks) <= 5 for masks in per_image.values())
    for masks in per_image.values():
        assert np.stack(masks).sum(axis=0).max() == 1  # each pixel in at most one accepted proposal


def test_sparse_proposals_of_a_known_blob():
    image = np.full((240, 320, 3), (128, 128, 128), np.uint8)
    image[40:120, 60:200] = (200, 40, 40)  # one red rectangle on grey
    (row,) = make_stage(ProposeStage).process(batch([image])).rows
    assert (row["bbox_x"], row["bbox_y"], row["bbox_w"], row["bbox_h"]) == (60, 40, 140, 80)
    assert row["area"] == 140 * 80 and row["rank"] == 0


def test_a_detection_as_a_box_gives_the_rows_of_its_whole_frame_mask(demo_images):
    from oval.adapters.base import Detection

    image = demo_images[0]
    h, w = image.shape[:2]
    mask = np.zeros((h, w), bool)
    mask[100:180, 50:300] = True
    mask[120, 50:300] = False  # a hole row: the box's pixels are not all set
    loose = BoxMask(np.ascontiguousarray(mask[90:200, 40:310]), 40, 90, h, w)  # empty rows and columns around
    rows = {}
    for form in (mask, loose):
        stage = make_stage(ProposeStage)
        stage.setup({"detector": _BrokenDetector([Detection(mask=form, score=0.8, label="sofa")])})
        (rows[type(form).__name__],) = stage.process(batch([image])).rows
    assert rows["BoxMask"] == rows["ndarray"]
    assert (rows["BoxMask"]["bbox_x"], rows["BoxMask"]["bbox_y"], rows["BoxMask"]["area"]) == (50, 100, 250 * 79)


def test_object_ids_are_stable_and_distinct(demo_images):
    a = make_stage(ProposeStage).process(batch(demo_images[:2])).rows
    b = make_stage(ProposeStage).process(batch(demo_images[:2])).rows
    assert [r["object_id"] for r in a] == [r["object_id"] for r in b]
    assert len({r["object_id"] for r in a}) == len(a)


def test_an_undecodable_image_is_an_error_row_and_the_rest_is_labeled(demo_images):
    b = batch(demo_images[:2])
    bad_id = b.frames[0]["image_id"]
    b.images[bad_id] = ImageDecodeError("corrupt", "img0.png: image file is truncated")
    result = make_stage(ProposeStage).process(b)
    assert [e["record_id"] for e in result.errors] == [bad_id]
    assert result.errors[0]["error_kind"] == "corrupt" and "img0.png" in result.errors[0]["message"]
    assert result.rows and all(r["image_id"] == b.frames[1]["image_id"] for r in result.rows)


class _FirstPromptFails:
    """A segmentor whose very first answer is unusable (score 0), then behaves like the fake."""

    def __init__(self) -> None:
        from oval.adapters.fake import FakeSegmentor

        self.inner, self.calls = FakeSegmentor(), 0

    def identity(self) -> dict:
        return {"kind": "first-fails"}

    def prepare(self, image):
        return self.inner.prepare(image)

    def segment(self, prepared, points):
        from oval.adapters.base import Mask

        masks = self.inner.segment(prepared, points)
        self.calls += 1
        return [Mask(mask=masks[0].mask, score=0.0), *masks[1:]] if self.calls == 1 else masks


def test_a_failed_prompt_does_not_end_the_dense_loop(demo_images):
    from oval.config import ProposeConfig
    from oval.stages.propose import dense_proposals

    masks = dense_proposals(demo_images[0], _FirstPromptFails(), ProposeConfig())
    assert len(masks) >= 10
    assert np.stack([m.full() for m, _ in masks]).any(axis=0).mean() > 0.8  # most of the image ends up covered


class _BrokenDetector:
    """Answers that do not fit the image: a mask of the wrong size, then a score out of range."""

    def __init__(self, answer):
        self.answer = answer

    def identity(self):
        return {"kind": "broken"}

    def detect(self, images):
        return [self.answer for _ in images]


def test_detections_that_do_not_fit_the_image_are_errors_not_labels(demo_images):
    from oval.adapters.base import Detection

    image = demo_images[0]
    h, w = image.shape[:2]
    for answer, why in (
        ([Detection(mask=np.ones((h // 2, w), bool), score=0.9, label=None)], "mask for a"),
        ([Detection(mask=np.ones((h, w), bool), score=1.7, label=None)], "outside [0, 1]"),
        # Boxes (the fake detector's form): of another frame's size, and reaching past the frame's edge.
        ([Detection(mask=BoxMask(np.ones((30, 30), bool), 0, 0, h // 2, w), score=0.9, label=None)], "mask for a"),
        ([Detection(mask=BoxMask(np.ones((40, 40), bool), w - 20, 0, h, w), score=0.9, label=None)], "40x40 box at"),
    ):
        stage = make_stage(ProposeStage)
        stage.setup({"detector": _BrokenDetector(answer)})
        result = stage.process(batch([image]))
        assert result.rows == [] and len(result.errors) == 1
        assert result.errors[0]["error_kind"] == "parse" and why in result.errors[0]["message"]


class _Disks:
    """A segmentor that answers every point with a disk of radius 20: a plain background never becomes one mask."""

    def identity(self) -> dict:
        return {"kind": "disks"}

    def prepare(self, image):
        return image

    def segment(self, prepared, points):
        import cv2

        from oval.adapters.base import Mask

        out = []
        for x, y in points:
            disk = np.zeros(prepared.shape[:2], np.uint8)
            cv2.circle(disk, (x, y), 20, 1, -1)
            out.append(Mask(mask=disk.astype(bool), score=0.9))
        return out


def test_a_plain_image_with_one_large_background_reaches_the_budget():
    # The paper: "repeats until a fixed proposal budget is reached". One uncovered region must still get
    # several spaced points per round, and the round bound must not bind first.
    from oval.config import ProposeConfig
    from oval.stages.propose import dense_proposals

    image = np.full((480, 640, 3), 128, np.uint8)
    masks = dense_proposals(image, _Disks(), ProposeConfig())
    assert len(masks) == ProposeConfig().dense_budget == 40
    again = dense_proposals(image, _Disks(), ProposeConfig())
    assert [(m.box, m.crop.tobytes()) for m, _ in masks] == [(m.box, m.crop.tobytes()) for m, _ in again]  # seeded


def test_query_points_are_spread_over_a_large_region_and_skip_small_ones():
    from oval.config import ProposeConfig
    from oval.stages.propose import query_points

    free = np.zeros((480, 640), bool)
    free[:, :400] = True  # one large uncovered region
    free[10:15, 500:505] = True  # 25 px: below dense_min_area (60)
    cfg = ProposeConfig()
    points = query_points(free, cfg, np.random.default_rng(0))
    assert len(points) == cfg.dense_points_per_round
    assert all(x < 400 for x, _ in points)
    spacing = cfg.dense_point_spacing * 640
    assert min(np.hypot(a[0] - b[0], a[1] - b[1]) for i, a in enumerate(points) for b in points[i + 1 :]) >= spacing
    assert query_points(np.zeros((480, 640), bool), cfg, np.random.default_rng(0)) == []


def test_the_dense_loop_ends_when_no_uncovered_region_is_left(demo_images):
    from oval.adapters.fake import FakeSegmentor
    from oval.config import ProposeConfig
    from oval.stages.propose import dense_proposals

    masks = dense_proposals(demo_images[2], FakeSegmentor(), ProposeConfig(dense_budget=1000))
    assert 10 < len(masks) < 1000  # stopped by coverage, not by the budget or the round bound
    assert np.stack([m.full() for m, _ in masks]).any(axis=0).mean() > 0.85


def test_sparse_keeps_every_detection_by_default():
    # The paper's COCO average is 11.56 objects per image, so a cap of 12 would bind; by default there is none.
    image = np.full((480, 640, 3), (128, 128, 128), np.uint8)
    colours = [(200, 40, 40), (40, 200, 40), (40, 40, 200), (200, 200, 40)]
    for k in range(16):
        r, c = divmod(k, 4)
        image[20 + r * 110 : 90 + r * 110, 20 + c * 150 : 120 + c * 150] = colours[(r + c) % 4]
    rows = make_stage(ProposeStage).process(batch([image])).rows
    assert len(rows) == 16
    capped = make_stage(ProposeStage, propose={"sparse_max_detections": 5}).process(batch([image])).rows
    assert len(capped) == 5


def _reference_query_points(free, cfg, rng):
    """The query points as first written: every pool pixel listed, then drawn from the list."""
    import cv2

    n, comp, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=4)
    keep = stats[:, cv2.CC_STAT_AREA] >= cfg.dense_min_area
    keep[0] = False
    if not keep.any():
        return []
    regions = keep[comp]
    core = cv2.erode(regions.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    pool = np.flatnonzero(core)
    if not pool.size:
        pool = np.flatnonzero(regions)
    h, w = free.shape
    spacing = cfg.dense_point_spacing * max(h, w)
    chosen = []
    for flat in rng.choice(pool, size=min(pool.size, 64 * cfg.dense_points_per_round)):
        y, x = divmod(int(flat), w)
        if all((x - cx) ** 2 + (y - cy) ** 2 >= spacing**2 for cx, cy in chosen):
            chosen.append((x, y))
            if len(chosen) == cfg.dense_points_per_round:
                break
    return chosen


def test_query_points_are_the_draws_of_the_listed_pool_pixels():
    """Drawing the k-th pool pixel by row counts gives exactly the points (and leaves the generator exactly
    where) drawing from the list of every pool pixel did: regions all kept, small ones dropped, only thin ones,
    none, at ScanNet's size and small."""
    from oval.config import ProposeConfig
    from oval.stages.propose import query_points

    cfg = ProposeConfig()
    shapes = [(968, 1296), (480, 640), (37, 23)]
    rng = np.random.default_rng(7)
    cases = []
    for h, w in shapes:
        yy, xx = np.mgrid[0:h, 0:w]
        blobs = np.zeros((h, w), bool)
        for _ in range(25):
            r = rng.integers(2, max(3, min(h, w) // 8))
            blobs |= (xx - rng.integers(0, w)) ** 2 + (yy - rng.integers(0, h)) ** 2 < r**2
        cases += [~blobs, ~blobs & (rng.random((h, w)) < 0.97), rng.random((h, w)) < 0.02, np.zeros((h, w), bool)]
        thin = np.zeros((h, w), bool)
        thin[::7] = True  # one-pixel lines: no core after erosion, every region thin
        specks = rng.random((h, w)) < 0.002  # with specks too small to keep between the lines
        cases += [thin, thin | specks]
    found = 0
    for k, free in enumerate(cases):
        ours, theirs = np.random.default_rng(k), np.random.default_rng(k)
        points = query_points(free, cfg, ours)
        assert points == _reference_query_points(free, cfg, theirs), k
        assert ours.random() == theirs.random(), k
        assert query_points(free.astype(np.uint8) * 255, cfg, np.random.default_rng(k)) == points, k  # 0/255
        found += len(points) > 0
    assert found >= 8  # most cases have regions to draw from


class _HalfMasks(_Disks):
    """A segmentor whose masks are half the image's height."""

    def segment(self, prepared, points):
        from oval.adapters.base import Mask

        return [Mask(mask=np.ones((prepared.shape[0] // 2, prepared.shape[1]), bool), score=0.9) for _ in points]


def test_a_segmentor_mask_that_does_not_fit_the_image_is_an_error_not_a_crash():
    stage = make_stage(ProposeStage, proposer="dense")
    stage.setup({"segmentor": _HalfMasks()})
    result = stage.process(batch([np.full((480, 640, 3), 128, np.uint8)]))
    assert result.rows == [] and len(result.errors) == 1
    assert result.errors[0]["error_kind"] == "parse"
    assert result.errors[0]["message"] == "proposer returned a bool (240, 640) mask for a (480, 640) image"
