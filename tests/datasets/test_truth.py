"""Ground-truth instances read from COCO-style JSON, nuImages tables and the demo, keyed like the readers' frames."""

import base64
import json

import numpy as np
import pytest
from pycocotools import mask as mask_utils

from oval.datasets.base import DatasetError
from oval.datasets.truth import normalize_name, open_truth
from oval.ids import image_id

W, H = 640, 480


def _rect(x0: int, y0: int, x1: int, y1: int) -> list[list[float]]:
    return [[x0, y0, x1, y0, x1, y1, x0, y1]]


def coco_instances(path, synonyms: bool = False) -> None:
    """One 640x480 image: a chair (polygon), a dining table (uncompressed RLE), a cup on the table (polygon),
    a bottle nobody predicts, and a crowd of people (ignored)."""
    table = np.zeros((H, W), np.uint8)
    table[200:400, 300:500] = 1
    counts, run, value = [], 0, 0
    for v in table.flatten(order="F"):  # column-major runs, starting with zeros, as COCO's RLE
        if v != value:
            counts.append(run)
            run, value = 0, v
        run += 1
    counts.append(run)
    cats = [
        {"id": 62, "name": "chair"},
        {"id": 67, "name": "dining table"},
        {"id": 47, "name": "cup"},
        {"id": 44, "name": "bottle"},
        {"id": 1, "name": "person"},
    ]
    if synonyms:
        cats[1] = {"id": 67, "name": "dining_table", "synonyms": ["table", "dinner_table"]}
    doc = {
        "images": [{"id": 1, "file_name": "000000000001.jpg", "width": W, "height": H}],
        "annotations": [
            {"id": 10, "image_id": 1, "category_id": 62, "iscrowd": 0, "segmentation": _rect(100, 100, 200, 300)},
            {
                "id": 11,
                "image_id": 1,
                "category_id": 67,
                "iscrowd": 0,
                "segmentation": {"size": [H, W], "counts": counts},
            },
            {"id": 12, "image_id": 1, "category_id": 47, "iscrowd": 0, "segmentation": _rect(350, 250, 380, 280)},
            {"id": 13, "image_id": 1, "category_id": 44, "iscrowd": 0, "segmentation": _rect(550, 50, 600, 150)},
            {"id": 14, "image_id": 1, "category_id": 1, "iscrowd": 1, "segmentation": _rect(0, 0, 50, 50)},
        ],
        "categories": cats,
    }
    if synonyms:  # LVIS names its images by URL, not file name
        doc["images"][0] = {
            "id": 1,
            "coco_url": "http://images.cocodataset.org/train2017/000000000001.jpg",
            "width": W,
            "height": H,
        }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


COCO_IMAGE = image_id("coco", "train2017/000000000001.jpg")


def test_coco_instances_decode_polygons_and_rle_and_skip_crowds(tmp_path):
    coco_instances(tmp_path / "annotations" / "instances_train2017.json")
    truth = open_truth("coco", str(tmp_path))
    assert COCO_IMAGE in truth and len(truth) == 1 and not truth.has_synonyms
    chair, table, cup, bottle = truth.instances(COCO_IMAGE)
    assert [i.category for i in (chair, table, cup, bottle)] == ["chair", "dining table", "cup", "bottle"]
    assert table.mask.shape == (H, W) and table.mask.sum() == 200 * 200 and table.mask[300, 400]
    assert chair.mask[200, 150] and not chair.mask[200, 250] and cup.mask[260, 360]


def test_an_lvis_file_names_images_by_url_and_brings_synonyms(tmp_path):
    coco_instances(tmp_path / "lvis_v1_val.json", synonyms=True)
    truth = open_truth("coco", str(tmp_path), [str(tmp_path / "lvis_v1_val.json")])
    assert truth.has_synonyms and truth.instances(COCO_IMAGE)[1].synonyms == ("table", "dinner_table")


def test_nuimages_masks_are_base64_rle_and_categories_their_last_part(tmp_path):
    mask = np.zeros((900, 1600), np.uint8)
    mask[400:500, 700:900] = 1
    rle = mask_utils.encode(np.asfortranarray(mask))
    version = tmp_path / "v1.0-mini"
    version.mkdir()
    files = ["samples/CAM_FRONT/a.jpg", "samples/CAM_BACK/b.jpg"]
    (version / "sample_data.json").write_text(
        json.dumps([{"token": f"sd{k}", "filename": f} for k, f in enumerate(files)])
    )
    (version / "category.json").write_text(json.dumps([{"token": "c1", "name": "vehicle.car"}]))
    ann = {
        "token": "o1",
        "sample_data_token": "sd0",
        "category_token": "c1",
        "mask": {"size": [900, 1600], "counts": base64.b64encode(rle["counts"]).decode()},
    }
    (version / "object_ann.json").write_text(json.dumps([ann]))
    truth = open_truth("nuimages", str(tmp_path))
    (car,) = truth.instances(image_id("nuimages", files[0]))
    assert car.category == "car" and car.mask.sum() == 100 * 200 and car.mask[450, 800]
    assert truth.instances(image_id("nuimages", files[1])) == []  # a frame with no object: annotated, empty


def test_the_demo_names_instances_as_its_labels_do(demo_root):
    from oval.datasets.demo.generate import generate_image

    rel, _, rows = generate_image(0)
    instances = open_truth("demo", demo_root).instances(image_id("demo", rel))
    assert [i.category for i in instances] == [f"{r['colour']} {r['category']}" for r in rows]
    assert all(i.mask.sum() == r["area"] for i, r in zip(instances, rows, strict=True))


def test_datasets_without_instance_truth_and_bad_files_are_named(tmp_path):
    with pytest.raises(DatasetError, match="dataset 'scannet' has no instance ground truth.*coco, nuimages, demo"):
        open_truth("scannet", str(tmp_path))
    with pytest.raises(DatasetError, match="no annotations/instances_<split>.json under"):
        open_truth("coco", str(tmp_path))
    bad = tmp_path / "annotations" / "instances_val2017.json"
    bad.parent.mkdir()
    bad.write_text('{"images": []')
    with pytest.raises(DatasetError, match="instances_val2017.json: not valid JSON"):
        open_truth("coco", str(tmp_path))
    bad.write_text('{"images": []}')
    with pytest.raises(DatasetError, match="not a COCO instances file"):
        open_truth("coco", str(tmp_path))


@pytest.mark.parametrize(
    ("name", "normal"),
    [
        ("Chairs", "chair"),
        ("  the   Dining_Table ", "dining table"),
        ("a glass", "glass"),
        ("bow_(weapon)", "bow"),
        ("bus", "bus"),
        ("potted plants", "potted plant"),
    ],
)
def test_normalisation_is_case_whitespace_articles_and_a_plural_s(name, normal):
    assert normalize_name(name) == normal
