"""The label run end to end: the CLI on a tiny demo dataset through the session's Ray instance."""

import json

import duckdb
import pyarrow.dataset as pads
import pytest
from typer.testing import CliRunner

from oval.cli.main import app
from oval.schemas import AnnotationRow, arrow_schema

runner = CliRunner()


def _label(run_dir, demo_root, *extra):
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--shard-size", "8", *extra]
    return runner.invoke(app, args)


@pytest.fixture(scope="module")
def sparse_run(ray_session, demo_root, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run") / "demo-sparse"
    result = _label(run_dir, demo_root)
    assert result.exit_code == 0, result.output
    return run_dir, result


def _annotations(run_dir) -> list[tuple]:
    return duckdb.sql(f"select * from '{run_dir}/annotations/*.parquet' order by object_id").fetchall()


def test_label_writes_the_annotations_table(sparse_run):
    run_dir, result = sparse_run
    assert "24 (" in result.output and "per image" in result.output and "annotations" in result.output
    table = pads.dataset(str(run_dir / "annotations"), format="parquet").to_table()
    assert table.schema.remove_metadata() == arrow_schema(AnnotationRow).remove_metadata()
    rows = table.to_pylist()
    assert len(rows) >= 24 * 3
    assert {r["verdict"] for r in rows} <= {"accept", "reject", "skip"} and {"accept", "reject"} <= {
        r["verdict"] for r in rows
    }
    assert all(0 <= r["anchor_x"] <= 1000 and 0 <= r["anchor_y"] <= 1000 for r in rows)
    assert all(r["label"] and r["reason"] and r["proposer"] == "sparse" for r in rows)
    assert len({r["object_id"] for r in rows}) == len(rows)
    counts = dict(duckdb.sql(f"select verdict, count(*) from '{run_dir}/annotations/*.parquet' group by 1").fetchall())
    assert sum(counts.values()) == len(rows)
    for table_name in ("frames", "proposals", "objects", "descriptions", "judgments", "pools", "annotations"):
        assert len(list((run_dir / "_commits" / table_name).glob("shard-*.json"))) == 3  # 24 frames / 8 per shard
        assert {p.suffix for p in (run_dir / table_name).iterdir()} == {".parquet"}  # table folders: only Parquet


def test_rerun_computes_nothing_and_changes_nothing(sparse_run, demo_root):
    run_dir, _ = sparse_run
    before = _annotations(run_dir)
    result = _label(run_dir, demo_root)
    assert result.exit_code == 0, result.output
    assert "0 of 3 shards computed" in result.output
    assert _annotations(run_dir) == before


def test_the_summary_counted_from_markers_equals_the_one_counted_from_the_data(sparse_run):
    from oval.pipeline.summary import _count_files, _count_markers
    from oval.rundir import RunDir
    from oval.stages import STAGES

    run_dir, _ = sparse_run
    run = RunDir.open(str(run_dir))
    complete = {s.output_table: [run.current(s.output_table, i) for i in run.shard_ids] for s in STAGES}
    from_markers = _count_markers(STAGES, complete)
    assert from_markers == _count_files(run.store, STAGES, complete)
    counts, objects, labeled, _ = from_markers
    assert labeled == 24 and objects == sum(counts.values()) > 24


def test_plan_says_what_a_run_would_compute_and_computes_nothing(sparse_run, demo_root, tmp_path):
    fresh = _label(tmp_path / "fresh", demo_root, "--plan")
    assert fresh.exit_code == 0, fresh.output
    assert "24 frames in 3 shards" in fresh.output
    assert "propose   3 of 3 shards to compute (3 not computed yet)" in fresh.output
    assert "annotate  3 of 3 shards to compute (3 waits for objects)" in fresh.output
    assert not (tmp_path / "fresh" / "proposals").exists()  # frames committed, nothing else
    assert len(list((tmp_path / "fresh" / "_commits" / "frames").glob("shard-*.json"))) == 3
    run_dir, _ = sparse_run
    done = _label(run_dir, demo_root, "--plan")
    assert done.exit_code == 0, done.output
    assert "propose   0 of 3 shards to compute" in done.output and "annotate  0 of 3" in done.output


def test_json_prints_the_summary_written_beside_the_run_and_quiet_prints_nothing(sparse_run, demo_root):
    run_dir, _ = sparse_run
    result = _label(run_dir, demo_root, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)  # one JSON object and nothing else on stdout
    assert data["complete"] is True and data["shards_run"] == 0 and data["images"] == 24
    assert data["objects"] == data["accept"] + data["reject"] + data["skip"] > 24
    assert json.loads((run_dir / "summary.json").read_text()) == data
    quiet = _label(run_dir, demo_root, "--quiet")
    assert quiet.exit_code == 0 and quiet.output == ""


def test_two_fresh_runs_give_identical_annotations(sparse_run, demo_root, tmp_path):
    run_dir, _ = sparse_run
    result = _label(tmp_path / "again", demo_root)
    assert result.exit_code == 0, result.output
    assert _annotations(tmp_path / "again") == _annotations(run_dir)


def test_dense_run_yields_more_objects_per_image(sparse_run, demo_root, tmp_path):
    run_dir, _ = sparse_run
    result = _label(tmp_path / "dense", demo_root, "--proposer", "dense", "--limit", "8")
    assert result.exit_code == 0, result.output
    q = (
        "select count(*) / count(distinct image_id) from '{}/annotations/*.parquet' "
        "where image_id in (select image_id from '{}/frames/*.parquet')"
    )
    dense = duckdb.sql(q.format(tmp_path / "dense", tmp_path / "dense")).fetchall()[0][0]
    sparse = duckdb.sql(q.format(run_dir, tmp_path / "dense")).fetchall()[0][0]
    assert dense > 2 * sparse


def test_resuming_into_a_run_of_another_proposer_is_refused(sparse_run, demo_root):
    run_dir, _ = sparse_run
    result = _label(run_dir, demo_root, "--proposer", "dense")
    assert result.exit_code == 2
    assert "proposer: 'sparse' -> 'dense'" in result.output and "run.json" in result.output


def test_each_annotations_file_names_its_dataset_root(sparse_run, demo_root):
    """image_path is relative to the dataset root, so the table folder alone says where the images are."""
    import os

    import pyarrow.parquet as pq

    run_dir, _ = sparse_run
    for path in sorted((run_dir / "annotations").glob("*.parquet")):
        meta = pq.read_schema(path).metadata
        assert meta[b"oval.dataset"] == b"demo" and meta[b"oval.dataset_root"].decode() == demo_root
        root = meta[b"oval.image_root"].decode()
        for rel in pq.read_table(path, columns=["image_path"]).column("image_path").to_pylist():
            assert os.path.isfile(os.path.join(root, rel))
    kv = duckdb.sql(
        f"select value from parquet_kv_metadata('{run_dir}/annotations/*.parquet') where key = 'oval.dataset_root'"
    ).fetchall()
    assert {v.decode() for (v,) in kv} == {demo_root}


def test_defaults_live_under_oval_home_and_a_missing_one_says_where_it_looked(tmp_path, monkeypatch):
    monkeypatch.setenv("OVAL_HOME", str(tmp_path / "project"))
    result = runner.invoke(app, ["check-models"])
    assert result.exit_code == 2
    assert f"{tmp_path / 'project'}/configs/models.example.yaml: not found under OVAL_HOME=" in result.output
    result = runner.invoke(app, ["report", "judge-ablation"])
    assert result.exit_code == 2 and "golden/demo: not found under OVAL_HOME=" in result.output
    from oval.datasets import resolve_root
    from oval.home import default_path

    assert resolve_root("demo", None) == str(tmp_path / "project" / "data" / "demo")
    assert default_path("runs/demo-sparse") == str(tmp_path / "project" / "runs" / "demo-sparse")
    monkeypatch.delenv("OVAL_HOME")
    assert resolve_root("demo", None) == "data/demo"  # relative to where the command runs, as printed


def test_unknown_dataset_and_missing_root_are_one_line_errors(tmp_path):
    result = runner.invoke(app, ["label", "nosuch", "--run-dir", str(tmp_path / "x")])
    assert result.exit_code == 2 and "unknown dataset 'nosuch'" in result.output
    result = runner.invoke(
        app, ["label", "folder", "--root", str(tmp_path / "missing"), "--run-dir", str(tmp_path / "y")]
    )
    assert result.exit_code == 2 and "does not exist" in result.output and "OVAL_FOLDER_ROOT" in result.output


def test_fused_stages_write_the_same_files_and_judge_decodes_no_image(sparse_run, demo_root, tmp_path):
    from oval.rundir import Markers, RunStore

    from .serial import digests

    config = tmp_path / "fused.yaml"
    config.write_text("resources:\n  fuse: [anchor, judge, pools, annotate]\n")
    run_dir = tmp_path / "fused"
    result = _label(run_dir, demo_root, "--config", str(config))
    assert result.exit_code == 0, result.output
    assert "and 2 stage worker pool(s)" in result.output  # propose with anchor; describe with the rest
    tables = ("proposals", "objects", "descriptions", "judgments", "pools", "annotations", "errors")

    def files(run) -> dict[str, str]:
        return {rel: sha for rel, sha in digests(run).items() if rel.split("/")[0] in tables}

    assert len(files(run_dir)) == 2 * 6 * 3 and files(run_dir) == files(sparse_run[0])  # data, errors; 3 shards

    def decoded(run) -> dict[str, int]:
        markers = Markers(RunStore.open(str(run), create=False))
        return {t: sum(m.stats["images_decoded"] for m in markers.readable([t])) for t in ("proposals", "judgments")}

    images_with_objects = len(duckdb.sql(f"select distinct image_id from '{run_dir}/objects/*.parquet'").fetchall())
    assert decoded(sparse_run[0]) == {"proposals": 24, "judgments": images_with_objects}
    assert decoded(run_dir) == {"proposals": 24, "judgments": 0}  # the describe stage's decodes, shared


def _contents(run_dir) -> dict[str, bytes]:
    """Every file of a run (tables, markers, errors, run.json, summary), by path; not the fencing epoch, which
    every driver that takes the run's lock moves on, a plan's included."""
    files = {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}
    return {k: v for k, v in files.items() if k != "_commits/epoch.json"}


def test_a_plan_under_a_new_config_deletes_nothing_and_names_what_changed(sparse_run, demo_root, tmp_path):
    """`--plan` with a new judge setting says which shards a run would delete and why, and changes nothing:
    every table, marker and run.json stay as they were, so `oval resume` goes on under the old config. The
    run itself then deletes them, says so with the same reason, and records the lines in its summary."""
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(sparse_run[0], run_dir)
    config = tmp_path / "judge.yaml"
    config.write_text("judge:\n  image: annotated\n")
    before = _contents(run_dir)
    planned = _label(run_dir, demo_root, "--config", str(config), "--plan")
    assert planned.exit_code == 0, planned.output
    lines = [
        'judgments: 3 shards made under another fingerprint (judge.image: "plain" -> "annotated")',
        "pools: 3 shards made under another fingerprint (its input judgments changed)",
        "annotations: 3 shards made under another fingerprint (its inputs judgments, pools changed)",
    ]
    for line in lines:
        assert line + "\n" in planned.output, planned.output
    assert "a run deletes those shards; this plan deleted none of them" in planned.output
    assert "judge     3 of 3 shards to compute (3 config, code or model changed)" in planned.output
    after = _contents(run_dir)
    assert after == before
    resumed = runner.invoke(app, ["resume", str(run_dir)])
    assert resumed.exit_code == 0 and "0 of 3 shards computed" in resumed.output, resumed.output
    ran = _label(run_dir, demo_root, "--config", str(config), "--json")
    assert ran.exit_code == 0, ran.output
    assert all(f"{line}: deleted, computing again" in ran.stderr for line in lines), ran.stderr
    assert json.loads(ran.stdout)["superseded"] == lines
    again = _label(run_dir, demo_root, "--config", str(config), "--plan")
    assert "fingerprint" not in again.output and "judge     0 of 3 shards to compute" in again.output


def test_a_run_under_a_new_shard_size_says_which_frame_shards_it_replaced_and_what_went_with_them(
    sparse_run, demo_root, tmp_path
):
    """24 frames in shards of 8 made again in shards of 12: the plan deletes nothing; the run replaces two
    frame shards, drops the third, and deletes the 18 shards of the stage tables computed from the three."""
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(sparse_run[0], run_dir)
    replaced = "frames: 2 shards replaced (shard_size: 8 -> 12), with the 12 shards computed from them"
    unused = "frames: 1 shard no longer used (this listing fills fewer shards), with the 6 shards computed from them"
    before = _contents(run_dir)
    planned = _label(run_dir, demo_root, "--shard-size", "12", "--plan")
    assert planned.exit_code == 0, planned.output
    assert f"{replaced}\n{unused}\na run deletes those shards; this plan deleted none of them\n" in planned.output
    assert "propose   2 of 2 shards to compute (2 frames replaced)" in planned.output
    assert _contents(run_dir) == before
    ran = _label(run_dir, demo_root, "--shard-size", "12", "--json")
    assert ran.exit_code == 0, ran.output
    assert f"{replaced}: deleted, computing again" in ran.stderr and f"{unused}: deleted" in ran.stderr, ran.stderr
    summary = json.loads(ran.stdout)
    assert summary["superseded"] == [replaced, unused] and (summary["images"], summary["shards"]) == (24, 2)
    assert sorted(p.name for p in (run_dir / "_commits" / "annotations").iterdir()) == [
        "shard-00000.json",
        "shard-00001.json",
    ]
