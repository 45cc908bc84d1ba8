"""`oval export coco` read back by pycocotools' own COCO API."""

import json
import os

import duckdb
import numpy as np
from pycocotools.coco import COCO
from typer.testing import CliRunner

from oval.cli.main import app

runner = CliRunner()


def _export(run, out, *args):
    result = runner.invoke(app, ["export", "coco", str(run), "--out", str(out), *args])
    assert result.exit_code == 0, result.output
    return result.output


def test_pycocotools_reads_every_object_with_its_anchor_inside_its_mask(demo_run, demo_root, tmp_path):
    output = _export(demo_run, tmp_path / "all.json", "--verdict", "all", "--masks")
    coco = COCO(str(tmp_path / "all.json"))
    rows = duckdb.sql(f"select object_id, label, verdict from '{demo_run}/annotations/*.parquet'").fetchall()
    assert len(coco.getAnnIds()) == len(rows) and f"{len(rows)} objects on" in output
    assert {c["name"] for c in coco.loadCats(coco.getCatIds())} == {label for _, label, _ in rows}
    assert {a["oval"]["verdict"] for a in coco.loadAnns(coco.getAnnIds())} == {v for _, _, v in rows}
    root = coco.dataset["info"]["image_root"]
    assert root == os.path.abspath(demo_root)
    for image in coco.loadImgs(coco.getImgIds()):
        assert os.path.isfile(os.path.join(root, image["file_name"]))
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=image["id"])):
            mask = coco.annToMask(ann)
            assert mask.shape == (image["height"], image["width"]) and mask.sum() == ann["area"]
            kx, ky, visible = ann["keypoints"]
            assert visible == 2 and mask[int(ky), int(kx)]  # the interior anchor lies on its mask
            x, y, w, h = ann["bbox"]
            ys, xs = np.nonzero(mask)
            assert (x, y, w, h) == (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)


def test_without_masks_boxes_come_from_the_annotations_within_a_pixel(demo_run, tmp_path):
    _export(demo_run, tmp_path / "masks.json", "--masks")
    _export(demo_run, tmp_path / "boxes.json")
    exact = json.loads((tmp_path / "masks.json").read_text())["annotations"]
    approx = json.loads((tmp_path / "boxes.json").read_text())["annotations"]
    assert [a["oval"]["object_id"] for a in exact] == [a["oval"]["object_id"] for a in approx]
    assert all(a["oval"]["verdict"] == "accept" for a in approx) and "segmentation" not in approx[0]
    for e, a in zip(exact, approx, strict=True):
        (ex, ey, ew, eh), (ax, ay, aw, ah) = e["bbox"], a["bbox"]
        assert ax <= ex + 0.01 and ay <= ey + 0.01 and ax + aw >= ex + ew - 0.01 and ay + ah >= ey + eh - 0.01
        assert ex - ax < 1.5 and ey - ay < 1.5 and (ax + aw) - (ex + ew) < 1.5 and (ay + ah) - (ey + eh) < 1.5


def test_a_bad_verdict_and_a_folder_that_is_not_a_run_are_named(demo_run, tmp_path):
    result = runner.invoke(
        app, ["export", "coco", str(demo_run), "--out", str(tmp_path / "x.json"), "--verdict", "ok"]
    )
    assert result.exit_code == 2 and "--verdict 'ok': choose accept, reject, skip or all" in result.output
    result = runner.invoke(app, ["export", "coco", str(tmp_path), "--out", str(tmp_path / "x.json")])
    assert result.exit_code == 2 and "not an OVAL run directory (no run.json)" in result.output


def test_the_streamed_file_is_the_document_json_would_write_with_ids_in_order(demo_run, tmp_path, monkeypatch):
    """The export is written in batches (here of 7 rows, so every batch boundary is crossed), and the bytes
    are those `json.dumps` gives the whole document: ids count up from 1, each image before its objects."""
    import oval.interchange.coco as coco

    monkeypatch.setattr(coco, "BATCH", 7)
    _export(demo_run, tmp_path / "small-batches.json", "--verdict", "all")
    monkeypatch.undo()
    _export(demo_run, tmp_path / "one-batch.json", "--verdict", "all")
    data = (tmp_path / "small-batches.json").read_bytes()
    assert data == (tmp_path / "one-batch.json").read_bytes()
    document = json.loads(data)
    assert json.dumps(document).encode() == data
    assert [i["id"] for i in document["images"]] == list(range(1, len(document["images"]) + 1))
    assert [a["id"] for a in document["annotations"]] == list(range(1, len(document["annotations"]) + 1))
    first = {}
    for a in document["annotations"]:
        first.setdefault(a["image_id"], a["id"])
    assert list(first) == sorted(first)  # images are numbered as their objects first appear
