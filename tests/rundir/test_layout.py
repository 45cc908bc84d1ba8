"""The run directory as other tools and people see it: Parquet-only table folders, strays, the old layout."""

from __future__ import annotations

import json
import os
import shutil

import duckdb
import pytest
from typer.testing import CliRunner

from oval.cli.main import app
from oval.rundir import RunStore, marked_shards, read_committed, read_marker

runner = CliRunner()
TABLES = ["frames", "proposals", "objects", "descriptions", "judgments", "pools", "annotations"]


def _committed_rows(run_dir, table: str) -> int:
    store = RunStore.open(str(run_dir), create=False)
    return sum(
        read_committed(store, f"{table}/shard-{s:05d}.parquet", read_marker(store, table, s)).num_rows
        for s in marked_shards(store, table)
    )


@pytest.mark.parametrize("table", ["annotations", "frames"])
def test_any_parquet_reader_reads_exactly_the_committed_rows_of_a_table_folder(demo_run, table):
    import datasets
    import polars

    expected = _committed_rows(demo_run, table)
    assert expected > 0
    assert polars.read_parquet(str(demo_run / table) + "/").height == expected
    loaded = datasets.load_dataset("parquet", data_dir=str(demo_run / table), split="train")
    assert loaded.num_rows == expected
    assert (
        duckdb.sql(f"select count(*) from read_parquet('{demo_run}/{table}/*.parquet')").fetchall()[0][0] == expected
    )


def test_a_stray_file_is_flagged_by_status_and_moved_aside_by_label(demo_run, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(demo_run, run_dir)
    shutil.copy(run_dir / "annotations" / "shard-00000.parquet", run_dir / "annotations" / "stray.parquet")
    glob = f"{run_dir}/annotations/*.parquet"
    assert duckdb.sql(f"select count(*) - count(distinct object_id) from '{glob}'").fetchall()[0][0] > 0  # duplicates

    status = runner.invoke(app, ["status", str(run_dir)])
    assert status.exit_code == 1
    assert "not committed annotations/stray.parquet: no commit marker names this file" in status.output
    assert json.loads(runner.invoke(app, ["status", str(run_dir), "--json"]).output)["unnamed"] == [
        "annotations/stray.parquet"
    ]

    result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--shard-size", "8"])
    assert result.exit_code == 0, result.output
    assert "moved aside a file no commit marker names: annotations/stray.parquet -> _strays/" in result.output
    assert (run_dir / "_strays" / "annotations" / "stray.parquet").is_file()  # kept, not deleted
    assert duckdb.sql(f"select count(*) - count(distinct object_id) from '{glob}'").fetchall()[0][0] == 0
    assert runner.invoke(app, ["status", str(run_dir)]).exit_code == 0


def test_an_interrupted_commits_file_is_removed_not_kept(demo_run, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(demo_run, run_dir)
    os.remove(run_dir / "_commits" / "annotations" / "shard-00002.json")  # killed between its file and marker
    result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--shard-size", "8"])
    assert result.exit_code == 0, result.output
    assert "moved aside" not in result.output and not (run_dir / "_strays").exists()
    assert "1 of 3 shards computed" in result.output


def _to_old_layout(run_dir) -> int:
    moved = 0
    for table in TABLES:
        for p in (run_dir / "_commits" / table).glob("shard-*.json"):
            kind = "failed" if p.name.endswith(".failed.json") else "done"
            p.rename(run_dir / table / f"_{p.name.split('.')[0]}.{kind}.json")
            moved += 1
    shutil.rmtree(run_dir / "_commits")
    return moved


def test_an_old_layout_run_is_refused_by_readers_and_migrated_by_resume(demo_run, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(demo_run, run_dir)
    moved = _to_old_layout(run_dir)
    for cmd in (["status", str(run_dir)], ["report", "stats", str(run_dir)]):
        result = runner.invoke(app, cmd)
        assert result.exit_code == 2, result.output
        assert "uses OVAL's old layout" in result.output and f"run `oval resume {run_dir}` once" in result.output
    result = runner.invoke(app, ["resume", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert f"moved {moved} commit marker(s) of an older OVAL" in result.output
    assert "0 of 3 shards computed" in result.output  # nothing recomputed: the markers still vouch for the files
    assert runner.invoke(app, ["status", str(run_dir)]).exit_code == 0
