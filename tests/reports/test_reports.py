"""stats and view through the CLI on a labeled demo run."""

import json
import shutil

import duckdb
import pytest
from typer.testing import CliRunner

from oval.cli.main import app

from ..rundir.helpers import recommit

runner = CliRunner()


def test_stats_counts_match_the_annotations(demo_run, tmp_path):
    result = runner.invoke(app, ["report", "stats", str(demo_run), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    (row,) = json.loads((tmp_path / "stats.json").read_text())["rows"]
    counts = dict(
        duckdb.sql(f"select verdict, count(*) from '{demo_run}/annotations/*.parquet' group by 1").fetchall()
    )
    assert (row["dataset"], row["proposer"], row["frames"]) == ("demo", "sparse", 24)
    assert row["accepted"] == counts.get("accept", 0) and row["rejected"] == counts.get("reject", 0)
    assert row["objects_per_image"] == pytest.approx(sum(counts.values()) / 24)
    top = row["top_rejection_reasons"]
    assert 1 <= len(top) <= 3 and top == sorted(top, key=lambda r: -r["n"])


def test_view_is_self_contained_and_escapes_model_text(demo_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(demo_run, run_dir)

    def hostile(rows):  # what a hostile model answer would commit
        rows[0]["label"] = '<script>alert("x")</script>'
        rows[0]["reason"] = '"><img src=x onerror=alert(1)>'
        return rows

    recommit(run_dir, "annotations", 0, hostile)
    result = runner.invoke(app, ["report", "view", str(run_dir), "--images", "24"])
    assert result.exit_code == 0, result.output
    page = (run_dir / "reports" / "view.html").read_text()
    assert page.count("<script") == 1 and 'alert("x")</script>' not in page and "onerror=alert(1)>" not in page
    assert "&lt;script&gt;" in page and "http" not in page.replace("http-equiv", "")  # nothing fetched from a network
    assert page.count('<div class="card" id="img-') == 24 and page.count("data:image/jpeg;base64,") == 24
    # The one inline script (the filters) is allowed by its hash; the policy allows nothing else.
    import base64
    import hashlib
    import re

    (script,) = re.findall(r"<script>(.*?)</script>", page, re.S)
    digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
    assert f"script-src 'sha256-{digest}'" in page and "default-src 'none'" in page
    for control in ("f-verdict", "f-dataset", "f-proposer", "f-label", "f-boxes"):
        assert f'id="{control}"' in page
    # Every drawn object has its box, its number and the data the filters read.
    drawn = page.count('<g class="obj" data-verdict=')
    assert drawn == page.count('<rect class="box"') == page.count('<li class="obj"') > 24


def test_view_of_one_image_and_an_image_that_is_not_in_the_run(demo_run, tmp_path):
    import duckdb

    ((image_id, n),) = duckdb.sql(
        f"select image_id, count(*) from '{demo_run}/annotations/*.parquet' group by 1 order by 2 desc limit 1"
    ).fetchall()
    out = tmp_path / "one.html"
    result = runner.invoke(app, ["report", "view", str(demo_run), "--image", image_id, "--out", str(out)])
    assert result.exit_code == 0, result.output
    page = out.read_text()
    assert page.count('<div class="card" id="img-') == 1 and f'id="img-{image_id}"' in page
    assert page.count('<li class="obj"') == n
    result = runner.invoke(app, ["report", "view", str(demo_run), "--image", "nope", "--out", str(out)])
    assert result.exit_code == 2 and "--image nope: no object of" in result.output


def test_anchor_numbers_stay_inside_the_picture():
    from oval.reports.view import number_position

    w, h, size = 480, 360, 12
    for x, y in [(2, 2), (478, 2), (2, 358), (478, 358), (240, 180), (470, 100)]:
        nx, ny = number_position(x, y, w, h, size)
        assert 0 < nx and nx + 2 * size <= w and ny - size >= 0 and ny <= h, (x, y, nx, ny)
    assert number_position(240, 180, w, h, size) == (248, 174)  # away from the edges: up and right


def test_the_view_of_a_folder_that_is_not_a_run_says_so(tmp_path):
    result = runner.invoke(app, ["report", "view", str(tmp_path)])
    assert result.exit_code == 2
    assert result.output == f"error: {tmp_path}: not an OVAL run directory (no run.json); `oval label` makes one\n"


REASONS = [
    "Near-duplicate of 0123456789abcdef",
    "The point at (412, 88) lies on the WALL, not on the chair.",
    "Café table: 3 legs visible; label says 2 chairs",
    "éabcdef0123456789 is not an id here, nor is 0123456789abcdef0",
    "ÉTAGÈRE with 12 books",
    "Plain reason without anything to normalise",
]


def test_reason_key_is_the_sql_normalisation():
    """The key annotate writes equals the expression `report stats` falls back to for older files."""
    from oval.reports.stats import REASON_KEY_SQL
    from oval.text import reason_key

    con = duckdb.connect()
    for reason in REASONS:
        (sql,) = con.execute(f"SELECT {REASON_KEY_SQL} FROM (SELECT ? AS reason)", [reason]).fetchone()
        assert reason_key(reason) == sql, reason
    assert reason_key(REASONS[0]) == "near-duplicate of <id>"
    assert reason_key(REASONS[1]) == "the point at (#, #) lies on the wall, not on the chair."


def test_stats_count_reasons_the_same_from_reason_key_and_from_older_files(demo_run, tmp_path):
    """A run whose annotations have reason_key and the same run with the column dropped (files written
    before it existed, read through the SQL fallback) give the same top rejection reasons."""
    from oval.reports.stats import stats_report

    assert "reason_key" in duckdb.sql(f"select * from '{demo_run}/annotations/*.parquet' limit 0").columns
    from oval.rundir import RunStore, commit_shard, data_file, read_committed, read_marker

    old = tmp_path / "old"
    shutil.copytree(demo_run, old)
    store = RunStore.open(str(old), create=False)
    for shard in range(3):  # the demo run's 24 frames in shards of 8
        marker = read_marker(store, "annotations", shard)
        files = {rel: read_committed(store, rel, marker) for rel in marker.files}
        rel = data_file("annotations", shard)
        files[rel] = files[rel].drop_columns(["reason_key"])
        commit_shard(store, "annotations", shard, marker.fingerprint, files, marker.stats, marker.inputs)
    new_rows, old_rows = stats_report([str(demo_run)])["rows"], stats_report([str(old)])["rows"]
    assert [r["top_rejection_reasons"] for r in new_rows] == [r["top_rejection_reasons"] for r in old_rows]
    assert new_rows[0]["top_rejection_reasons"]
    # Both together: one run read through reason_key, the other through the fallback, counted as one.
    both = stats_report([str(demo_run), str(old)])["rows"]
    doubled = [[{**r, "n": 2 * r["n"]} for r in row["top_rejection_reasons"]] for row in new_rows]
    assert [r["top_rejection_reasons"] for r in both] == doubled


@pytest.fixture(scope="module")
def failed_run(ray_session, tmp_path_factory, demo_images):
    """A complete folder run of 4 images in 2 shards; the 2 of the second shard fail in propose (an empty file
    and a corrupt JPEG)."""
    import cv2
    import numpy as np

    base = tmp_path_factory.mktemp("failed-run")
    root = base / "data"
    root.mkdir()
    cv2.imwrite(str(root / "a.png"), demo_images[0])  # objects
    cv2.imwrite(str(root / "b.png"), np.full((480, 640, 3), 128, np.uint8))  # flat grey: no object at all
    (root / "c.png").write_bytes(b"")  # fails: empty
    (root / "d.jpg").write_bytes(b"\xff\xd8 not a jpeg")  # fails: corrupt
    args = ["label", "folder", "--root", str(root), "--run-dir", str(base / "run"), "--shard-size", "2", "-q"]
    labeled = runner.invoke(app, args)
    assert labeled.exit_code == 1 and "2 of 4 images failed" in labeled.output  # complete, with failures
    return base / "run"


def test_the_view_counts_a_failed_image_as_failed_not_as_an_image_without_objects(failed_run, tmp_path):
    import re

    result = runner.invoke(app, ["report", "view", str(failed_run), "--out", str(tmp_path / "v.html")])
    assert result.exit_code == 0, result.output
    page = (tmp_path / "v.html").read_text()
    assert "4 images (2 failed, left out of the plots)," in page
    bars = dict(re.findall(r"<title>(\d+) objects: (\d+) images</title>", page))
    assert bars["0"] == "1"  # b.png alone: before, the two failed images were counted here too
    assert sum(int(n) for n in bars.values()) == 2


def _stats_row(run_dir, tmp_path) -> dict:
    result = runner.invoke(app, ["report", "stats", str(run_dir), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    (row,) = json.loads((tmp_path / "stats.json").read_text())["rows"]
    return row


def test_stats_leaves_failed_images_out_of_objects_per_image(failed_run, tmp_path):
    """An image that failed has no objects: before, it counted as an image with none, and lowered the average."""
    objects = duckdb.sql(f"select count(*) from '{failed_run}/annotations/*.parquet'").fetchall()[0][0]
    assert objects > 0
    row = _stats_row(failed_run, tmp_path)
    assert (row["dataset"], row["frames"], row["failed_images"], row["total"]) == ("folder", 4, 2, objects)
    assert row["objects_per_image"] == pytest.approx(objects / 2)
    table = (tmp_path / "stats.md").read_text().splitlines()
    assert table[2].startswith("| dataset | proposer | frames | failed_images | accepted |")
    assert table[4].startswith(f"| folder | sparse | 4 | 2 | {row['accepted']} |")
    # The compaction record counts them from the markers' file entries, so no error file is read.
    record = json.loads((failed_run / "_commits" / "compacted.json").read_text())
    assert record["error_rows"]["proposals"] == 2


def test_stats_counts_failed_images_from_the_markers_without_a_compaction(failed_run, tmp_path):
    """A record from before `error_rows`, and a run with no compaction at all, give the same count."""
    run = tmp_path / "run"
    shutil.copytree(failed_run, run)
    record_file = run / "_commits" / "compacted.json"
    record = json.loads(record_file.read_text())
    del record["error_rows"]
    record_file.write_text(json.dumps(record))
    assert _stats_row(run, tmp_path / "old-record")["failed_images"] == 2
    record_file.unlink()
    row = _stats_row(run, tmp_path / "no-record")
    assert (row["frames"], row["failed_images"]) == (4, 2)


@pytest.mark.parametrize("shard, frames, failed", [(0, 2, 2), (1, 2, 0)])
def test_stats_of_a_partial_run_counts_the_failed_images_of_its_annotated_shards(
    failed_run, tmp_path, shard, frames, failed
):
    """With one shard's annotations missing, only the other shard's frames and failures count."""
    from oval.rundir.layout import marker_file

    run = tmp_path / "run"
    shutil.copytree(failed_run, run)
    (run / marker_file("annotations", shard)).unlink()  # as if the run were still labeling that shard
    result = runner.invoke(app, ["report", "stats", str(run), "--out", str(tmp_path), "--allow-partial"])
    assert result.exit_code == 0 and result.output.startswith("PARTIAL"), result.output
    (row,) = json.loads((tmp_path / "stats.json").read_text())["rows"]
    assert (row["frames"], row["failed_images"]) == (frames, failed)
    if failed == frames:  # shard 1 alone: both of its images failed, so there is no average to give
        assert row["total"] == 0 and row["objects_per_image"] is None
    else:
        assert row["objects_per_image"] == pytest.approx(row["total"] / 2)


def test_stats_of_a_folder_holding_two_datasets_gives_each_its_failed_images(failed_run, tmp_path):
    """A folder another tool wrote (no run.json) may hold several datasets: each failed image is counted in
    its own frame's dataset."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    folder = tmp_path / "other-tool"
    for table in ("frames", "annotations", "errors"):
        shutil.copytree(failed_run / table, folder / table)
    for frames_file in (folder / "frames").glob("*.parquet"):
        frames = pq.read_table(frames_file)
        moved = pc.equal(frames["image_path"], "c.png")  # one failed image becomes another dataset's
        frames = frames.set_column(
            frames.schema.get_field_index("dataset"), "dataset", pc.if_else(moved, "other", frames["dataset"])
        )
        pq.write_table(frames, frames_file)
    result = runner.invoke(app, ["report", "stats", str(folder), "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    rows = {r["dataset"]: r for r in json.loads((tmp_path / "stats.json").read_text())["rows"]}
    assert {d: (r["frames"], r["failed_images"]) for d, r in rows.items()} == {"folder": (3, 1), "other": (1, 1)}
    assert rows["other"]["objects_per_image"] is None  # its one image failed: no average to give
    assert rows["folder"]["objects_per_image"] == pytest.approx(rows["folder"]["total"] / 2)
