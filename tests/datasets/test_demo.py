import numpy as np
import pyarrow.parquet as pq

from oval.datasets import get_reader
from oval.datasets.demo.generate import generate_image
from tests.conftest import TINY_DEMO_IMAGES


def test_generation_is_deterministic_and_has_ground_truth():
    path_a, image_a, gt_a = generate_image(7)
    path_b, image_b, gt_b = generate_image(7)
    assert path_a == path_b and np.array_equal(image_a, image_b) and gt_a == gt_b
    assert image_a.shape == (480, 640, 3)
    assert {"wall", "floor"} <= {r["category"] for r in gt_a}


def test_demo_reader_lists_every_image_with_provenance(demo_root):
    frames = list(get_reader("demo").frames(demo_root))
    assert len(frames) == TINY_DEMO_IMAGES
    assert frames[0]["image_path"] == "images/scene000/00000.png" and frames[0]["scene"] == "scene000"
    assert len({f["image_id"] for f in frames}) == TINY_DEMO_IMAGES
    gt = pq.read_table(f"{demo_root}/ground_truth.parquet")
    assert set(gt.column("image_path").to_pylist()) == {f["image_path"] for f in frames}
