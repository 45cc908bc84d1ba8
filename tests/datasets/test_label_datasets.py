"""`oval label scannet` on a raw .sens layout through Ray, then the leakage proof."""

import duckdb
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
