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
    assert "<script" not in page and "onerror=alert(1)>" not in page
    assert "&lt;script&gt;" in page and "http" not in page.replace("http-equiv", "")  # nothing fetched from a network
    assert page.count('<div class="card">') == 24 and page.count("data:image/jpeg;base64,") == 24


def test_the_view_of_a_folder_that_is_not_a_run_says_so(tmp_path):
    result = runner.invoke(app, ["report", "view", str(tmp_path)])
    assert result.exit_code == 2
    assert result.output == f"error: {tmp_path}: not an OVAL run directory (no run.json); `oval label` makes one\n"
