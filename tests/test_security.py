"""Trust boundaries, one hostile input per requirement."""

from __future__ import annotations

import json
import os
import pickle
import re
from pathlib import Path

import cv2
import duckdb
import pytest
from typer.testing import CliRunner

from oval import imaging
from oval.cli.main import app
from oval.datasets import DatasetError, get_reader
from oval.imaging import ImageDecodeError, decode_image
from oval.reports.db import report_connection
from tests.pipeline.serial import make_run, run_serial

runner = CliRunner()
PACKAGE = Path(__file__).parents[1] / "oval"


def test_a_manifest_cannot_point_outside_its_folder(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("image_path\n../../etc/passwd\n/etc/shadow\n")
    with pytest.raises(DatasetError) as err:
        list(get_reader("manifest").frames(str(manifest)))
    assert "row 2: image_path '../../etc/passwd'" in str(err.value) and "row 3: image_path '/etc/shadow'" in str(
        err.value
    )


def test_a_symlink_out_of_the_dataset_is_a_per_record_error_unless_allowed(tmp_path, demo_images):
    root, outside = tmp_path / "data", tmp_path / "secret"
    root.mkdir()
    outside.mkdir()
    cv2.imwrite(str(root / "inside.png"), demo_images[0])
    cv2.imwrite(str(outside / "private.png"), demo_images[1])
    os.symlink(outside / "private.png", root / "link.png")
    run = make_run(tmp_path / "run", str(root), dataset="folder", limit=None)
    run_serial(run)
    errors = duckdb.sql(f"select image_path, error_kind, message from '{tmp_path}/run/errors/*/*.parquet'").fetchall()
    assert errors == [("link.png", "unsafe_path", errors[0][2])] and "outside" in errors[0][2]
    allowed = make_run(tmp_path / "run2", str(root), dataset="folder", limit=None, allow_outside_root=True)
    run_serial(allowed)
    assert duckdb.sql(f"select count(*) from '{tmp_path}/run2/errors/*/*.parquet'").fetchall() == [(0,)]


class _Trap:
    def __reduce__(self):
        return (open, (str(Path(os.environ["OVAL_TRAP"])), "w"))


def test_pickles_in_a_dataset_are_never_unpickled(tmp_path, demo_images, monkeypatch):
    root = tmp_path / "data"
    root.mkdir()
    trap = tmp_path / "unpickled"
    monkeypatch.setenv("OVAL_TRAP", str(trap))
    payload = pickle.dumps(_Trap())
    (root / "cache.pkl").write_bytes(payload)
    (root / "evil.jpg").write_bytes(payload)
    cv2.imwrite(str(root / "ok.png"), demo_images[0])
    run_serial(make_run(tmp_path / "run", str(root), dataset="folder", limit=None))
    assert not trap.exists()
    frames = duckdb.sql(f"select image_path from '{tmp_path}/run/frames/*.parquet' order by 1").fetchall()
    assert frames == [("evil.jpg",), ("ok.png",)]  # the .pkl is not even listed
    (kind,) = duckdb.sql(f"select error_kind from '{tmp_path}/run/errors/*/*.parquet'").fetchall()
    assert kind == ("not_an_image",)
    source = "\n".join(p.read_text() for p in PACKAGE.rglob("*.py"))
    assert not re.search(r"\bimport pickle\b|pickle\.load|torch\.load|cloudpickle\.load", source)


def test_an_injected_filter_value_is_bound_not_pasted(demo_run, tmp_path):
    result = runner.invoke(
        app, ["report", "stats", str(demo_run), "--dataset", "x' OR 1=1 --", "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "stats.json").read_text())["rows"] == []
    runner.invoke(app, ["report", "stats", str(demo_run), "--dataset", "demo", "--out", str(tmp_path)])
    assert len(json.loads((tmp_path / "stats.json").read_text())["rows"]) == 1


def test_report_connections_read_only_their_folders_and_stay_locked(tmp_path, demo_run):
    con = report_connection(str(demo_run))
    assert con.execute(f"select count(*) from read_parquet('{demo_run}/annotations/*.parquet')").fetchone()[0] > 0
    (tmp_path / "other.csv").write_text("a\n1\n")
    with pytest.raises(duckdb.PermissionException):
        con.execute(f"select * from read_csv('{tmp_path}/other.csv')").fetchall()
    with pytest.raises(duckdb.Error, match="configuration"):
        con.execute("SET enable_external_access = true")


def test_image_byte_and_pixel_caps_are_per_record_errors(monkeypatch):
    ok, png = cv2.imencode(".png", cv2.cvtColor(__import__("numpy").zeros((10, 10, 3), "uint8"), cv2.COLOR_RGB2BGR))
    monkeypatch.setattr(imaging, "MAX_BYTES", 50)
    with pytest.raises(ImageDecodeError) as err:
        decode_image(png.tobytes(), "big.png")
    assert err.value.kind == "too_large" and "big.png" in str(err.value)
    monkeypatch.setattr(imaging, "MAX_BYTES", 10**9)
    monkeypatch.setattr(imaging, "MAX_PIXELS", 50)
    with pytest.raises(ImageDecodeError) as err:
        decode_image(png.tobytes(), "many.png")
    assert err.value.kind == "decompression_bomb"
    with pytest.raises(ImageDecodeError) as err:
        decode_image(b"GIF89a" + b"\x00" * 32, "anim.gif")
    assert err.value.kind in ("unsupported_format", "not_an_image", "corrupt")


def test_ray_binds_locally_without_a_dashboard_and_warns_about_unauthenticated_clusters():
    import inspect

    from oval.pipeline import execute

    assert execute.cluster_warning("10.0.0.5:6379", {}) is not None
    assert execute.cluster_warning("10.0.0.5:6379", {"RAY_AUTH_MODE": "token"}) is None
    source = inspect.getsource(execute.init_ray)
    assert "include_dashboard=False" in source and '_node_ip_address="127.0.0.1"' in source


def test_a_root_resolves_many_paths_as_realpath_does_each_link_included(tmp_path):
    """`InsideRoot` resolves each folder once; each path still gets what `realpath` gives it, and a link out of
    the root, as the file itself or as a folder on the way, is refused."""
    from oval.paths import InsideRoot, UnsafePath

    root, outside = tmp_path / "data", tmp_path / "secret"
    (root / "scene0").mkdir(parents=True)
    outside.mkdir()
    (root / "scene0" / "a.png").write_bytes(b"a")
    (outside / "b.png").write_bytes(b"b")
    os.symlink(root / "scene0" / "a.png", root / "scene0" / "same.png")  # a link inside: allowed
    os.symlink(outside / "b.png", root / "scene0" / "out.png")  # the file is a link out
    os.symlink(outside, root / "elsewhere")  # a folder on the way is a link out
    os.symlink(root / "scene0", root / "alias")  # a folder link that stays inside
    inside = InsideRoot(str(root))
    for rel in ("scene0/a.png", "scene0/same.png", "alias/a.png", "scene0/missing.png", "top.png"):
        assert inside.resolve(rel) == os.path.realpath(root / rel)
    for rel in ("scene0/out.png", "elsewhere/b.png", "../secret/b.png", "/etc/passwd", "scene0\\a.png"):
        with pytest.raises(UnsafePath):
            inside.resolve(rel)
