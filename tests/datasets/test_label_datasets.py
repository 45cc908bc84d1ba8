"""`oval label scannet` on a raw .sens layout through Ray, then the leakage proof."""

import duckdb
import numpy as np
from typer.testing import CliRunner

from oval.cli.main import app

from .fixtures import pose_at, write_sens

runner = CliRunner()


def test_label_scannet_sens_in_place_and_prove_no_leakage(ray_session, tmp_path, demo_images):
    root = tmp_path / "scannet"
    write_sens(root / "scans" / "scene0001_00" / "scene0001_00.sens", demo_images[:4], [pose_at(x) for x in range(4)])
    write_sens(root / "scans" / "scene0002_00" / "scene0002_00.sens", demo_images[4:6], [pose_at(0), pose_at(1)])
    write_sens(root / "scans_test" / "scene0707_00" / "scene0707_00.sens", demo_images[:1], [pose_at(0)])
    exclude = tmp_path / "eval.txt"
    exclude.write_text("scene0002_00  # an evaluation scene of some benchmark\n")
    run_dir = tmp_path / "run"
    args = [
        "label",
        "scannet",
        "--root",
        str(root),
        "--run-dir",
        str(run_dir),
        "--exclude",
        str(exclude),
        "--frame-step",
        "2",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    frames = duckdb.sql(
        f"select scene, frame_index, pose[4] from '{run_dir}/frames/*.parquet' order by 1, 2"
    ).fetchall()
    assert frames == [("scene0001_00", 0, 0.0), ("scene0001_00", 2, 2.0)]
    labeled = duckdb.sql(f"select count(*) from '{run_dir}/annotations/*.parquet'").fetchall()[0][0]
    assert labeled > 0  # the JPEGs were decoded straight out of the .sens file
    proof = runner.invoke(app, ["report", "leakage", str(run_dir), "--exclude", str(exclude)])
    assert proof.exit_code == 0 and "no leakage" in proof.output
    assert "0 of" in proof.output and "annotations" in proof.output


def test_label_a_manifest_whose_paths_are_relative_to_its_folder(ray_session, tmp_path, demo_images):
    import cv2

    (tmp_path / "data" / "imgs").mkdir(parents=True)
    for i in range(3):
        cv2.imwrite(str(tmp_path / "data" / "imgs" / f"{i}.png"), cv2.cvtColor(demo_images[i], cv2.COLOR_RGB2BGR))
    manifest = tmp_path / "data" / "list.csv"
    manifest.write_text("image_path,scene\nimgs/0.png,a\nimgs/1.png,a\nimgs/2.png,b\n")
    run_dir = tmp_path / "run"
    result = runner.invoke(app, ["label", "manifest", "--root", str(manifest), "--run-dir", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert "3 (3 with objects, 0 failed)" in result.output
    sizes = duckdb.sql(f"select width, height from '{run_dir}/frames/*.parquet' order by image_path").fetchall()
    assert sizes == [(im.shape[1], im.shape[0]) for im in demo_images[:3]]  # read from the PNG headers


def test_a_raw_scannet_run_is_reviewed_in_place_and_its_exports_refuse_container_paths(
    ray_session, tmp_path, demo_images
):
    """Every frame of a raw ScanNet scene is JPEG bytes inside its .sens file, and its image_path names the
    .sens. The review page showed "not a decodable image" for every card (exit 0), and `golden export`
    stopped on the first image. They now read each frame at its offset. Exports and mixtures name an image
    by its path, which here would be one .sens file for every frame of a scene: they refuse, naming it."""
    import cv2

    root = tmp_path / "scannet"
    sens = root / "scans" / "scene0001_00" / "scene0001_00.sens"
    offsets = write_sens(sens, demo_images[:3], [pose_at(x) for x in range(3)])
    run_dir = tmp_path / "run"
    result = runner.invoke(app, ["label", "scannet", "--root", str(root), "--run-dir", str(run_dir)])
    assert result.exit_code == 0, result.output

    view = tmp_path / "view.html"
    result = runner.invoke(app, ["report", "view", str(run_dir), "--out", str(view)])
    assert result.exit_code == 0, result.output
    html = view.read_text()
    assert "not a decodable image" not in html and html.count('<image href="data:image/jpeg') == 3

    golden = tmp_path / "golden"
    result = runner.invoke(app, ["golden", "export", str(run_dir), "--out", str(golden), "--images", "3"])
    assert result.exit_code == 0, result.output
    frames = dict(duckdb.sql(f"select image_id, byte_offset from '{run_dir}/frames/*.parquet'").fetchall())
    data = sens.read_bytes()
    for png in sorted((golden / "images").glob("*.png")):
        at = frames[png.stem]
        assert at in offsets  # each golden image is a frame of the .sens, decoded from its own bytes
        frame = cv2.imdecode(np.frombuffer(data[at:], np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(cv2.imread(str(png)), frame)
    assert len(list((golden / "images").glob("*.png"))) == 3

    for args, reader in (
        (["export", "coco", str(run_dir), "--out", str(tmp_path / "c.json")], "a COCO reader"),
        (["export", "fiftyone", str(run_dir), "--out", str(tmp_path / "fo")], "FiftyOne"),
        (["export", "labelstudio", str(run_dir), "--out", str(tmp_path / "ls")], "Label Studio"),
        (["mix", str(run_dir), "--out", str(tmp_path / "mix")], "a trainer"),
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert f"{run_dir}: 3 of its images are frames inside container files" in result.output
        assert "scans/scene0001_00/scene0001_00.sens" in result.output and reader in result.output
    assert not any((tmp_path / name).exists() for name in ("c.json", "fo", "ls", "mix"))
