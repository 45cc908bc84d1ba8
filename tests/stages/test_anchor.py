import numpy as np

from oval.masks import encode_rle
from oval.stages import AnchorStage
from oval.stages.anchor import _interior, interior_point, normalize
from tests.stages.helpers import batch, make_stage


def test_interior_point_of_a_rectangle_is_its_centre():
    mask = np.zeros((100, 200), bool)
    mask[10:31, 50:71] = True  # 21 x 21: the centre pixel (60, 20) is the unique maximum
    assert interior_point(mask) == (60, 20)


def test_interior_point_of_an_l_shape_lies_in_the_thick_arm():
    mask = np.zeros((100, 100), bool)
    mask[10:90, 10:20] = True  # thin vertical arm, 10 px wide
    mask[60:90, 10:90] = True  # thick horizontal arm, 30 px tall
    x, y = interior_point(mask)
    # 15 px from the thick arm's top and bottom edges; along the arm every x from 24 on ties, the first wins.
    assert (x, y) == (24, 74)


def test_the_image_border_counts_as_boundary():
    mask = np.zeros((50, 50), bool)
    mask[:, :20] = True  # touches the left, top and bottom borders
    x, y = interior_point(mask)
    # Distance 10 from the left border and the mask edge at x=20; rows 9..40 tie, the first row wins.
    assert (x, y) == (9, 9)


def test_normalize_maps_pixel_centres_to_0_1000():
    assert normalize(0, 640) == 1
    assert normalize(639, 640) == 999
    assert normalize(320, 640) == 501
    assert normalize(0, 1) == 500


def _proposal(mask: np.ndarray) -> dict:
    ys, xs = np.nonzero(mask)
    return {
        "image_id": "img",
        "object_id": "o1",
        "proposer": "sparse",
        "score": 0.9,
        "mask_rle": encode_rle(mask),
        "height": mask.shape[0],
        "width": mask.shape[1],
        "area": int(mask.sum()),
        "bbox_x": int(xs.min()),
        "bbox_y": int(ys.min()),
        "bbox_w": int(np.ptp(xs) + 1),
        "bbox_h": int(np.ptp(ys) + 1),
    }


def test_anchor_stage_stores_pixels_and_normalised_coordinates():
    mask = np.zeros((480, 640), bool)
    mask[100:201, 300:401] = True
    result = make_stage(AnchorStage).process(batch([], proposals=[_proposal(mask)]))
    (row,) = result.rows
    assert (row["anchor_px_x"], row["anchor_px_y"]) == (350, 150)
    assert (row["anchor_x"], row["anchor_y"]) == (548, 314)
    assert row["interior_distance"] == 51.0
    assert (row["proposer"], row["width"], row["height"], row["score"]) == ("sparse", 640, 480, 0.9)
    assert abs(row["area_fraction"] - 101 * 101 / (480 * 640)) < 1e-6


def test_center_anchor_can_fall_outside_a_ring_while_interior_never_does():
    mask = np.zeros((200, 200), bool)
    mask[20:180, 20:180] = True
    mask[60:140, 60:140] = False  # a ring: its bbox centre is a hole
    interior = make_stage(AnchorStage).process(batch([], proposals=[_proposal(mask)])).rows[0]
    center = (
        make_stage(AnchorStage, anchor={"method": "center"}).process(batch([], proposals=[_proposal(mask)])).rows[0]
    )
    assert mask[interior["anchor_px_y"], interior["anchor_px_x"]]
    assert not mask[center["anchor_px_y"], center["anchor_px_x"]]


def test_ties_go_to_the_first_pixel_in_row_major_order_with_an_exact_distance():
    mask = np.zeros((20, 30), bool)
    mask[5:11, 7:17] = True  # 6 rows x 10 columns: the maximum (3) is shared by 2 x 6 pixels
    x, y, depth = _interior(mask)
    assert (x, y, depth) == (7 + 2, 5 + 2, 3.0)


def test_box_cropped_geometry_equals_the_whole_mask_computation():
    """The box (OpenCV's scan) and the centre's depth (a distance transform of the box alone, padded with
    background) are exactly what np.nonzero and a transform of the whole mask give, on 300 random masks of
    disks, holes and speckle, strided views included."""
    import cv2

    from oval.masks import bbox
    from oval.stages.anchor import _depth_at

    rng = np.random.default_rng(1)
    for _ in range(300):
        h, w = (int(v) for v in rng.integers(5, 160, 2))
        yy, xx = np.mgrid[0:h, 0:w]
        mask = np.zeros((h, w), bool)
        for _ in range(rng.integers(0, 4)):
            mask |= (xx - rng.integers(0, w)) ** 2 + (yy - rng.integers(0, h)) ** 2 < rng.integers(1, 40) ** 2
        if rng.random() < 0.3:
            mask &= rng.random((h, w)) < 0.8
        for m in (mask, mask[:, ::2]):
            ys, xs = np.nonzero(m)
            want = (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) if len(xs) else (0, 0, 0, 0)
            assert bbox(m) == tuple(int(v) for v in want)
        if mask.any():
            x0, y0, bw, bh = bbox(mask)
            cx, cy = x0 + bw // 2, y0 + bh // 2
            whole = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 3)[cy + 1, cx + 1]
            assert _depth_at(mask, cx, cy) == float(whole)


def test_the_mask_decoded_over_its_box_gives_the_anchor_the_whole_mask_gives():
    from oval.masks import bbox, decode_box_mask
    from oval.stages.anchor import _depth_at

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:968, 0:1296]
    for _ in range(20):
        cx, cy, r = rng.integers(0, 1296), rng.integers(0, 968), rng.integers(3, 300)
        mask = ((xx - cx) ** 2 + ((yy - cy) * rng.uniform(0.3, 3)) ** 2 < r**2) | (rng.random((968, 1296)) < 1e-5)
        if not mask.any():
            continue
        stored = decode_box_mask(encode_rle(mask), 968, 1296)  # as the anchor stage reads it
        assert stored.box == bbox(mask) and np.array_equal(stored.full(), mask)
        assert _interior(stored) == _interior(mask)
        x0, y0, w, h = bbox(mask)
        for x, y in ((x0 + w // 2, y0 + h // 2), (x0, y0), (0, 0)):  # the centre method's point, and others
            assert _depth_at(stored, x, y) == _depth_at(mask, x, y)


def test_a_corrupt_mask_fails_its_object_only():
    mask = np.zeros((480, 640), bool)
    mask[100:201, 300:401] = True
    bad = {**_proposal(mask), "object_id": "o2", "mask_rle": "0" + _proposal(mask)["mask_rle"][1:] + "P"}
    result = make_stage(AnchorStage).process(batch([], proposals=[_proposal(mask), bad]))
    assert [row["object_id"] for row in result.rows] == ["o1"]
    (error,) = result.errors
    assert (error["record_id"], error["error_kind"]) == ("o2", "corrupt_mask")
    assert error["message"] == "proposals row o2: RLE of a 480x640 mask ends inside a value"
