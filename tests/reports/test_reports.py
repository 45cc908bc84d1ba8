"""judge-ablation, stats and view through the CLI on a labeled demo run."""

import json
import shutil

import duckdb
import pytest
from typer.testing import CliRunner

from oval.cli.main import app

from ..rundir.helpers import recommit

runner = CliRunner()


def _ablation(golden, variants):
    result = runner.invoke(app, ["report", "judge-ablation", "--golden", str(golden), "--variants", variants])
    assert result.exit_code == 0, result.output
    report = json.loads((golden / "reports" / "judge-ablation.json").read_text())
    return result.output, {row["variant"]: row for row in report["variants"]}


def test_the_deployed_variant_reproduces_the_runs_verdicts_and_variants_differ(golden, demo_run, tmp_path):
    output, rows = _ablation(golden, "deployed,base,plain")
    assert "3 variant(s) computed, 0 from cache" in output
    runner.invoke(app, ["report", "golden", str(demo_run), "--golden", str(golden), "--out", str(tmp_path)])
    overall = json.loads((tmp_path / "golden.json").read_text())["overall"]
    # Re-judging the golden images with the run's own judge config gives the run's verdicts exactly.
    for key in ("balanced_accuracy", "recall_bad", "recall_good", "kappa", "agreement", "mcc", "n"):
        assert rows["deployed"][key] == pytest.approx(overall[key]), key
    assert rows["base"]["balanced_accuracy"] != rows["deployed"]["balanced_accuracy"]
    assert rows["plain"]["recall_bad"] != rows["base"]["recall_bad"]


def test_variants_are_cached_by_fingerprint(golden):
    _ablation(golden, "deployed,base")
    output, _ = _ablation(golden, "deployed,base,abstain")
    assert "1 variant(s) computed, 2 from cache" in output
    output, rows = _ablation(golden, "abstain")
    assert "0 variant(s) computed, 1 from cache" in output
    assert rows["abstain"]["coverage"] < 1.0  # abstentions are coverage, not a third class


def test_an_unknown_variant_is_named(golden):
    result = runner.invoke(app, ["report", "judge-ablation", "--golden", str(golden), "--variants", "nope"])
    assert result.exit_code == 2 and "unknown judge variant 'nope'" in result.output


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
