"""Resume through the CLI and Ray: kill -9 at several points, a dying worker, flaky servers, config edits."""

from __future__ import annotations

import glob
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import duckdb
import pytest
import yaml
from typer.testing import CliRunner

from oval.cli.main import app
from oval.pipeline.fingerprint import stage_fingerprints
from oval.pipeline.run import write_run_file
from oval.rundir import RunStore

from .serial import digests, make_run

runner = CliRunner()
ARGS = ["--limit", "16", "--shard-size", "4"]  # 4 shards, so a kill can land between any two commits
MARKERS = 4 * 7  # frames + six stages, per shard


def _label(run_dir: Path, demo_root: str, *extra: str):
    return runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *ARGS, *extra])


def _config(path: Path, values: dict) -> str:
    path.write_text(yaml.safe_dump(values))
    return str(path)


def _markers(run_dir: Path) -> int:
    return len(glob.glob(f"{run_dir}/_commits/*/shard-*[0-9].json"))


def _committed_at(run_dir: Path) -> dict[str, float]:
    return {
        p.parent.name + "/" + p.name: json.loads(p.read_text())["committed_at"]
        for p in sorted(run_dir.glob("_commits/*/shard-*[0-9].json"))
    }


@pytest.fixture(scope="module")
def reference(ray_session, demo_root, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    result = _label(run_dir, demo_root)
    assert result.exit_code == 0, result.output
    return run_dir


FUSED = {"resources": {"fuse": ["anchor", "judge", "pools", "annotate"]}}  # two pools; judge uses describe's decode


@pytest.mark.parametrize(("kill_after", "fused"), [(1, False), (9, False), (20, False), (9, True)])
def test_kill_9_then_rerun_gives_exactly_the_uninterrupted_result(reference, demo_root, tmp_path, kill_after, fused):
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir", str(run_dir)]
    if fused:  # fused stages commit one after the other in one actor: a kill can land between them (the
        # rerun below is unfused: pools are not part of a run's identity)
        cmd += ["--config", _config(tmp_path / "fused.yaml", FUSED)]
    # Its own session, so SIGKILL takes the driver and its local Ray (raylet, workers) down together.
    proc = subprocess.Popen(
        [*cmd, *ARGS], start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    while _markers(run_dir) < kill_after and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _markers(run_dir) < MARKERS, "the run finished before it could be killed"

    result = _label(run_dir, demo_root)
    assert result.exit_code == 0, result.output
    assert digests(run_dir) == digests(reference)  # same files, same bytes: nothing missing, nothing twice
    assert not [p for p in run_dir.rglob(".*") if ".tmp-" in p.name]  # killed writers' temp files are gone
    status = runner.invoke(app, ["status", str(run_dir), "--json"])
    assert json.loads(status.output)["next_step"] == "complete, nothing failed"


@pytest.mark.parametrize("fused", [False, True])
def test_a_worker_killed_mid_shard_is_restarted_without_duplicates(reference, demo_root, tmp_path, fused):
    crash = tmp_path / "crashed"
    values = {"fake": {"fault_kinds": ["captioner"], "crash_file": str(crash)}, **(FUSED if fused else {})}
    cfg = _config(tmp_path / "crash.yaml", values)
    result = _label(tmp_path / "run", demo_root, "--config", cfg)
    assert result.exit_code == 0, result.output
    assert crash.exists() and "killed by fault injection" in crash.read_text()  # a describe actor did die
    assert digests(tmp_path / "run") == digests(reference)


def test_flaky_servers_lose_nothing_and_failed_records_are_retried_exactly(reference, demo_root, tmp_path):
    flaky = {"fault_kinds": ["captioner", "condenser", "judge", "pools"], "transient_failure_rate": 0.4}
    retry = {"initial_backoff_s": 0.0}
    result = _label(
        tmp_path / "flaky", demo_root, "--config", _config(tmp_path / "f.yaml", {"fake": flaky, "retry": retry})
    )
    assert result.exit_code == 0, result.output
    assert "failed records │ none" in result.output
    assert digests(tmp_path / "flaky") == digests(reference)

    broken = {**flaky, "permanent_failure_rate": 0.1}
    run_dir = tmp_path / "broken"
    result = _label(run_dir, demo_root, "--config", _config(tmp_path / "b.yaml", {"fake": broken, "retry": retry}))
    # No image failed, but about 10% of the objects failed in each of describe, judge and pools: more than
    # max_failed_fraction (5%) of a stage's records, so the run exits 1 and says which stage and how many.
    assert result.exit_code == 1, result.output
    status = json.loads(runner.invoke(app, ["status", str(run_dir), "--json"]).output)
    failed = {s["stage"]: s["records_failed"] for s in status["stages"] if s["records_failed"]}
    assert set(failed) <= {"describe", "judge", "pools"} and all(set(k) == {"model"} for k in failed.values())
    over = re.findall(
        r"(\w+): (\d+) of (\d+) objects failed \(([\d.]+)%, more than max_failed_fraction 5%\)", result.output
    )
    assert over, result.output
    tables = {"describe": "descriptions", "judge": "judgments", "pools": "pools"}
    for stage, n, records, percent in over:
        assert int(n) == failed[stage]["model"] and int(n) / int(records) > 0.05
        assert float(percent) == round(100 * int(n) / int(records), 1)
        rows = duckdb.sql(f"select count(*) from '{run_dir}/{tables[stage]}/*.parquet'").fetchall()[0][0]
        assert int(records) == rows + int(n)  # the objects the stage was given: its rows and its failures
    assert "--failed-only" in status["next_step"] and status["complete"]
    text = runner.invoke(app, ["status", str(run_dir)]).output
    assert "describe" in text and "model:" in text and "4/4" in text

    healed = _config(tmp_path / "h.yaml", {"fake": {"fault_kinds": []}})
    result = runner.invoke(app, ["resume", str(run_dir), "--failed-only", "--config", healed])
    assert result.exit_code == 0, result.output
    assert "failed records │ none" in result.output
    assert digests(run_dir) == digests(reference)


def test_a_judge_change_rewrites_judge_pools_and_annotations_only(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    before = _committed_at(run_dir)
    before_digests = digests(run_dir)
    result = _label(run_dir, demo_root, "--config", _config(tmp_path / "j.yaml", {"judge": {"reasoning": "none"}}))
    assert result.exit_code == 0, result.output
    after = _committed_at(run_dir)
    rewritten = sorted({k.split("/")[0] for k in before if after[k] != before[k]})
    assert rewritten == ["annotations", "judgments", "pools"]
    kept = [k for k in digests(run_dir) if k.split("/")[0] in ("frames", "proposals", "objects", "descriptions")]
    assert all(digests(run_dir)[k] == before_digests[k] for k in kept)


def test_a_corrupt_committed_file_is_found_and_recomputed(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    target = run_dir / "annotations" / "shard-00002.parquet"
    data = bytearray(target.read_bytes())
    data[len(data) // 3] ^= 0xFF
    target.write_bytes(bytes(data))
    verify = runner.invoke(app, ["status", str(run_dir), "--verify"])
    assert "corrupt annotations/shard-00002" in verify.output
    result = _label(run_dir, demo_root)
    assert result.exit_code == 0, result.output
    assert "recomputing annotations/shard-00002" in result.output and "1 of 4 shards computed" in result.output
    assert digests(run_dir) == digests(reference)


def test_status_and_resume_name_a_missing_run_directory(tmp_path):
    for cmd in (["status", str(tmp_path / "nope")], ["resume", str(tmp_path / "nope")]):
        result = runner.invoke(app, cmd)
        assert result.exit_code == 2 and "no such run directory" in result.output


def test_status_and_resume_name_what_is_wrong_in_a_run_json_that_does_not_validate(tmp_path, demo_root):
    """A hand-edited or foreign run.json: one line per wrong key, never a traceback or a dump of the config."""
    run = make_run(tmp_path / "run", demo_root, limit=4, shard_size=4)
    write_run_file(RunStore.open(run.run_dir), run, stage_fingerprints(run), [0])
    path = tmp_path / "run" / "run.json"
    record = json.loads(path.read_text())
    del record["config"]["root"]
    record["config"]["shard_size"] = "many"
    path.write_text(json.dumps(record))
    for cmd in (["status", run.run_dir], ["resume", run.run_dir]):
        result = runner.invoke(app, cmd)
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
        assert result.output == (
            "error: invalid config: run.json: root: missing (a required key); run.json: shard_size: Input should "
            "be a valid integer, unable to parse string as an integer (got 'many')\n"
        )


def test_status_says_in_one_line_when_the_machine_refuses_a_read(tmp_path, monkeypatch):
    def refused(run_dir: str, verify: bool = False):
        raise PermissionError(13, "Permission denied", f"{run_dir}/_commits/frames")

    monkeypatch.setattr("oval.cli.status.run_status", refused)
    result = runner.invoke(app, ["status", str(tmp_path)])
    assert result.exit_code == 1
    assert result.output == f"error: {tmp_path}: [Errno 13] Permission denied: '{tmp_path}/_commits/frames'\n"
