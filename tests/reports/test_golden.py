import csv
import json
import shutil

import duckdb
import pytest
from sklearn.metrics import balanced_accuracy_score, cohen_kappa_score, matthews_corrcoef
from typer.testing import CliRunner

from oval.cli.main import app
from oval.datasets.demo.generate import generate_image
from oval.datasets.demo.truth import DemoTruth, label_is_right
from oval.masks import decode_rle
from oval.reports.golden import GoldenError, export_golden, load_golden
from oval.reports.metrics import METRICS

runner = CliRunner()


def test_demo_truth_reads_the_instance_under_the_point(demo_root):
    rel_path, _, instances = generate_image(0)
    truth = DemoTruth(demo_root)
    inst = next(r for r in instances if r["category"] not in ("wall", "floor"))
    mask = decode_rle(inst["mask_rle"], 480, 640)
    ys, xs = mask.nonzero()
    x, y = int(xs[len(xs) // 2]), int(ys[len(ys) // 2])
    label = f"{inst['colour']} {inst['category']}"
    assert truth.is_correct(rel_path, label, (x, y), (640, 480))
    assert not truth.is_correct(
        rel_path, f"purple {inst['category']}" if inst["colour"] != "purple" else "red x", (x, y), (640, 480)
    )
    assert label_is_right("red seat", "chair", "red") and not label_is_right("red stool", "chair", "red")


def test_golden_demo_samples_whole_images_with_verdicts_and_overlays(golden, demo_run):
    rows = load_golden(str(golden))
    images = {r.image_id for r in rows}
    assert len(images) == 12 and all(r.human_correct is not None for r in rows)
    assert {True, False} == {r.human_correct for r in rows}
    for image_id in images:
        assert (golden / "images" / f"{image_id}.png").exists() and (golden / "overlays" / f"{image_id}.jpg").exists()
    # Whole images: every object the run has on a sampled image is in the golden set.
    per_image = dict(
        duckdb.sql(f"select image_id, count(*) from '{demo_run}/annotations/*.parquet' group by 1").fetchall()
    )
    assert all(per_image[i] == sum(r.image_id == i for r in rows) for i in images)
    # index.html: each overlay embedded beside its rows, every row there with its current verdict.
    page = (golden / "index.html").read_text()
    assert page.count('<section id="img-') == 12 and page.count("data:image/jpeg;base64,") == 12
    assert page.count("<tr><td>") == len(rows) and "default-src 'none'" in page and "<script" not in page


def test_export_leaves_verdicts_empty_and_import_reports_every_bad_row(demo_run, tmp_path):
    out = tmp_path / "g"
    rows = export_golden([str(demo_run)], str(out), images=3)
    assert rows and all(r.human_correct is None for r in rows)
    with open(out / "golden.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert {r["human_correct"] for r in table} == {""}
    table[0]["anchor_x"] = "1200"
    table[1]["image_path"] = "../outside.png"
    table[2]["human_correct"] = "maybe"
    table[3]["object_id"] = table[4]["object_id"]
    with open(out / "golden.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    with pytest.raises(GoldenError) as err:
        load_golden(str(out))
    message = str(err.value)
    assert "golden.csv: 4 problem(s)" in message
    assert "row 2" in message and "anchor_x" in message and "less than or equal to 1000" in message
    assert "row 3" in message and "'..'" in message
    assert "row 4" in message and "human_correct" in message
    assert "appears twice" in message


def test_report_golden_matches_sklearn_on_the_joined_verdicts(golden, demo_run, tmp_path):
    result = runner.invoke(app, ["report", "golden", str(demo_run), "--golden", str(golden), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "balanced_accuracy" in result.output and "proposer=sparse" in result.output
    report = json.loads((tmp_path / "golden.json").read_text())
    assert set(report["overall"]) == {*METRICS, "ci"} and report["intervals"]["unit"] == "image"
    assert "95% intervals: 1000 bootstrap resamples of the golden images" in result.output
    for row in [report["overall"], *report["by_proposer"]]:
        for metric, ci in row["ci"].items():  # every defined metric's interval holds its own point estimate
            assert ci is None or ci[0] - 1e-9 <= row[metric] <= ci[1] + 1e-9, (metric, ci)
    assert (tmp_path / "golden.md").read_text().startswith("# Judge vs. human golden labels")
    verdicts = dict(duckdb.sql(f"select object_id, verdict from '{demo_run}/annotations/*.parquet'").fetchall())
    pairs = [(r.human_correct, verdicts[r.object_id]) for r in load_golden(str(golden))]
    t = [int(h) for h, v in pairs if v != "skip"]
    p = [int(v == "accept") for h, v in pairs if v != "skip"]
    overall = report["overall"]
    assert overall["n"] == len(t) == report["matched"]
    assert overall["kappa"] == pytest.approx(cohen_kappa_score(t, p))
    assert overall["mcc"] == pytest.approx(matthews_corrcoef(t, p))
    assert overall["balanced_accuracy"] == pytest.approx(balanced_accuracy_score(t, p))
    assert overall["label_accuracy"] == pytest.approx(sum(h for h, _ in pairs) / len(pairs))


def test_a_golden_set_from_other_runs_is_a_clear_error(golden, tmp_path, demo_run):
    other = tmp_path / "other"
    shutil.copytree(golden, other)
    with open(other / "golden.csv") as f:
        text = f.read()
    ids = {r.object_id for r in load_golden(str(golden))}
    for i, oid in enumerate(sorted(ids)):
        text = text.replace(oid, f"{i:016x}")
    (other / "golden.csv").write_text(text)
    result = runner.invoke(app, ["report", "golden", str(demo_run), "--golden", str(other)])
    assert result.exit_code == 2 and "none of its" in result.output


def test_an_unfilled_golden_set_says_to_fill_it_not_that_the_runs_are_wrong(demo_run, tmp_path):
    out = tmp_path / "unfilled"
    export_golden([str(demo_run)], str(out), 3, 0)
    result = CliRunner().invoke(app, ["report", "golden", str(demo_run), "--golden", str(out)])
    assert result.exit_code == 2
    assert "has a human verdict yet; fill human_correct in golden.csv" in result.output
    assert str(out / "HOWTO.txt") in result.output


def test_the_golden_protocol_is_the_papers(demo_run, tmp_path):
    """Images per dataset can be fixed (the paper: 30 COCO, 30 NaVILA, 25 nuScenes, 15 GrandTour), and an
    object is correct only if its point, noun phrase and short description all are."""
    out = tmp_path / "g"
    result = runner.invoke(app, ["golden", "export", str(demo_run), "--out", str(out), "--per-dataset", "demo=4"])
    assert result.exit_code == 0, result.output
    assert len({r.image_id for r in load_golden(str(out))}) == 4
    howto = (out / "HOWTO.txt").read_text()
    assert "only if all three are correct" in howto and "`description`" in howto and "the point" in howto
    for spec, message in [
        ("coco=30,demo=2", "--per-dataset: no images of 'coco' in these runs (they hold demo)"),
        ("demo=100000", "--per-dataset: not enough labeled images: demo has "),
        ("demo=0", "'demo=0' is not DATASET=IMAGES with IMAGES >= 1"),
        ("demo=2,demo=3", "'demo' given twice"),
    ]:
        bad = runner.invoke(
            app, ["golden", "export", str(demo_run), "--out", str(tmp_path / "x"), "--per-dataset", spec]
        )
        assert bad.exit_code == 2 and message in bad.output, (spec, bad.output)


def test_one_golden_folder_holds_an_interior_and_a_centre_run_of_the_same_images(demo_run, demo_root, tmp_path):
    """Paper, "Pseudo-label quality": "interior anchors are cleaner than center points". Both runs share
    their object ids (the same proposals), so golden rows name their anchor method, and one golden folder
    compares the two on the same images."""
    (tmp_path / "center.yaml").write_text("anchor:\n  method: center\n")
    center = tmp_path / "demo-center"
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(center), "--shard-size", "8"]
    result = runner.invoke(app, [*args, "--config", str(tmp_path / "center.yaml")])
    assert result.exit_code == 0, result.output
    golden = tmp_path / "golden"
    args = ["golden", "demo", "--run", str(demo_run), "--run", str(center), "--out", str(golden), "--images", "6"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    rows = load_golden(str(golden))
    by_method = {m: {r.object_id for r in rows if r.anchor_method == m} for m in ("interior", "center")}
    assert by_method["interior"] == by_method["center"] and by_method["interior"]  # the same objects, twice
    moved = sum(
        (a.anchor_x, a.anchor_y) != (b.anchor_x, b.anchor_y)
        for a in rows
        for b in rows
        if a.object_id == b.object_id and a.anchor_method == "interior" and b.anchor_method == "center"
    )
    assert moved > 0  # the centre run's points are elsewhere, so its verdicts are its own

    result = runner.invoke(
        app, ["report", "golden", str(demo_run), str(center), "--golden", str(golden), "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "golden.json").read_text())
    judged = sum(r.human_correct is not None for r in rows)
    assert report["matched"] == judged  # each golden row joined to its own run's verdict, once
    assert "anchor_method=interior" in result.output and "anchor_method=center" in result.output
    slices = {s["anchor_method"]: s for s in report["by_anchor_method"]}
    assert set(slices) == {"interior", "center"}
    for method, s in slices.items():
        mine = [r for r in rows if r.anchor_method == method and r.human_correct is not None]
        assert s["label_accuracy"] == pytest.approx(sum(r.human_correct for r in mine) / len(mine))

    result = runner.invoke(app, ["report", "judge-ablation", "--golden", str(golden), "--variants", "deployed"])
    assert result.exit_code == 0, result.output
    (deployed,) = json.loads((golden / "reports" / "judge-ablation.json").read_text())["variants"]
    assert deployed["n"] == report["overall"]["n"]  # no object judged twice or joined to the other run
    assert deployed["balanced_accuracy"] == pytest.approx(report["overall"]["balanced_accuracy"])


def test_overlay_numbers_are_white_on_black_and_inside_the_picture():
    """A marker near the right edge of a white image: its number is drawn left of it, inside, in white with a
    black outline (readable on light walls), and the marker colour is the same for every object."""
    import numpy as np

    from oval.reports.golden import _draw_overlay

    image = np.full((480, 640, 3), 255, np.uint8)
    canvas = _draw_overlay(image, [(636, 4, 17)])
    bgr = canvas.astype(int)
    black = (bgr.sum(axis=2) < 60).sum()
    assert black > 80  # the outline and the marker's ring
    text = canvas[:, 560:628]  # left of the marker: where the number had to go
    assert ((text.astype(int).sum(axis=2) < 60).sum()) > 20
    assert canvas[4, 636].tolist() == [0, 230, 255]  # the marker: one neutral colour (BGR), no verdict hint
