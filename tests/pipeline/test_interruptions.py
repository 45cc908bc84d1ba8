"""Interruptions a real run meets: a killed `--failed-only`, a killed driver whose workers live on, ^C in a
terminal, a full disk, a read-only folder, broken markers. Each ends identical (every file's sha256) to an
uninterrupted run."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from oval.cli.main import app
from oval.rundir import marker_file
from tests.terminal import Terminal

from .serial import digests

runner = CliRunner()
ARGS = ["--limit", "16", "--shard-size", "4"]
FLAKY = {
    "fake": {
        "fault_kinds": ["captioner", "condenser", "judge", "pools"],
        "transient_failure_rate": 0.4,
        "permanent_failure_rate": 0.1,
    },
    "retry": {"initial_backoff_s": 0.0},
}
HEALTHY = {"fake": {"fault_kinds": []}}


def _cfg(path: Path, values: dict) -> str:
    path.write_text(yaml.safe_dump(values))
    return str(path)


def _markers_since(run_dir: Path, t0: float) -> int:
    """Markers written since `t0`, counted while the run is live: a marker the run replaces between the
    listing and the stat is skipped (it is counted on the next poll)."""
    count = 0
    for path in run_dir.glob("_commits/*/shard-*[0-9].json"):
        try:
            count += path.stat().st_mtime >= t0
        except FileNotFoundError:
            pass
    return count


def _complete(run_dir: Path) -> bool:
    status = runner.invoke(app, ["status", str(run_dir), "--json"])
    return status.exit_code == 0 and json.loads(status.output)["complete"]


@pytest.fixture(scope="module")
def reference(ray_session, demo_root, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *ARGS])
    assert result.exit_code == 0, result.output
    return run_dir


@pytest.fixture(scope="module")
def flaky(ray_session, demo_root, tmp_path_factory) -> dict:
    """A flaky run before healing, the same run healed by one `--failed-only`, and how many markers that wrote."""
    base = tmp_path_factory.mktemp("flaky")
    flaky_cfg, healthy_cfg = _cfg(base / "flaky.yaml", FLAKY), _cfg(base / "healthy.yaml", HEALTHY)
    broken = base / "broken"
    result = runner.invoke(
        app, ["label", "demo", "--root", demo_root, "--run-dir", str(broken), *ARGS, "--config", flaky_cfg]
    )
    assert result.exit_code == 1 and "objects failed" in result.output, result.output  # over 5% of a stage's
    healed = base / "healed"
    shutil.copytree(broken, healed)
    t0 = time.time()
    result = runner.invoke(app, ["resume", str(healed), "--failed-only", "--config", healthy_cfg])
    assert result.exit_code == 0, result.output
    return {"broken": broken, "healed": healed, "healthy": healthy_cfg, "merges": _markers_since(healed, t0)}


@pytest.mark.parametrize("when", [0.0, 0.5, 0.85])
def test_a_killed_failed_only_resume_is_finished_by_the_next_one(flaky, reference, tmp_path, when):
    assert digests(flaky["healed"]) == digests(reference)  # the uninterrupted sequence heals completely
    run_dir = tmp_path / "run"
    shutil.copytree(flaky["broken"], run_dir)
    kill_after = max(1, int(when * flaky["merges"]))
    cmd = [sys.executable, "-m", "oval.cli.main", "resume", str(run_dir), "--failed-only"]
    cmd += ["--config", flaky["healthy"]]
    t0 = time.time()
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while _markers_since(run_dir, t0) < kill_after and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _markers_since(run_dir, t0) < flaky["merges"], "the resume finished before it could be killed"

    result = runner.invoke(app, ["resume", str(run_dir), "--failed-only", "--config", flaky["healthy"]])
    assert result.exit_code == 0, result.output
    assert digests(run_dir) == digests(flaky["healed"])
    assert _complete(run_dir)


def test_workers_of_a_killed_driver_cannot_commit_once_a_new_driver_runs(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir", str(run_dir)]
    proc = subprocess.Popen(
        [*cmd, *ARGS], start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.time() + 120
        while _markers_since(run_dir, 0) < 8 and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only: its raylet and workers live on for a while
        proc.wait()
        result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *ARGS])
        assert result.exit_code == 0, result.output
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    epoch = json.loads((run_dir / "_commits" / "epoch.json").read_text())
    assert epoch["epoch"] == 2
    late = []
    for path in run_dir.glob("_commits/*/shard-*[0-9].json"):
        marker = json.loads(path.read_text())
        assert marker["epoch"] in (1, 2)
        if marker["epoch"] == 1 and marker["committed_at"] > epoch["started_at"]:
            late.append(path.name)
    assert not late, f"markers committed by the killed driver's workers after the new driver began: {late}"
    assert digests(run_dir) == digests(reference)


def test_ctrl_c_in_a_terminal_stops_the_run_with_one_line_and_resume_finishes_it(reference, demo_root, tmp_path):
    """^C typed while shards are in flight: exit 130, one line naming the run as the user typed it, no
    traceback; `oval resume` then ends identical to an uninterrupted run. Each caption's first call fails and
    is retried 50 ms later (answers unchanged), so describe takes about 1.5 s a shard and ^C, typed at its
    first commit, cannot come after the run's end."""
    slow = _cfg(tmp_path / "slow.yaml", {"fake": {"fault_kinds": ["captioner"], "transient_failure_rate": 1.0,
                                                  "transient_failures": 1},
                                         "retry": {"initial_backoff_s": 0.05, "jitter": 0.0}})  # fmt: skip
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir", "run", *ARGS]
    terminal = Terminal([*cmd, "--config", slow], columns=100, cwd=tmp_path)
    typed = False
    described = tmp_path / "run" / "_commits" / "descriptions"
    for _ in terminal.chunks(poll_s=0.02, timeout_s=180):
        if not typed and list(described.glob("shard-*[0-9].json")):
            terminal.type(b"\x03")
            typed = True
    text = terminal.text()
    assert typed and terminal.returncode == 130, text[-3000:]
    assert (
        "interrupted: every committed shard is kept; `oval resume run` (or the same command) finishes the rest" in text
    )
    assert "Traceback" not in text and "Exception ignored" not in text, text[-3000:]
    assert not _complete(tmp_path / "run")
    result = runner.invoke(app, ["resume", str(tmp_path / "run"), "--config", _cfg(tmp_path / "ok.yaml", HEALTHY)])
    assert result.exit_code == 0, result.output
    assert digests(tmp_path / "run") == digests(reference)


@contextlib.contextmanager
def _mounted_tmpfs(where: Path, options: str):
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"needs the right to mount a tmpfs: {done.stderr.decode().strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _fill(folder: Path) -> Path:
    ballast = folder / ".ballast"
    with contextlib.suppress(OSError), open(ballast, "wb") as f:
        while True:
            f.write(b"\0" * 4096)
            f.flush()
    return ballast


def test_a_full_disk_stops_the_run_with_one_line_and_resume_finishes_it(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    with _mounted_tmpfs(run_dir / "annotations", "size=1m") as folder:
        ballast = _fill(folder)
        result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *ARGS])
        assert result.exit_code == 1, result.output
        assert "Traceback" not in result.output and "DataContext" not in result.output
        errors = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert errors == [
            f"error: no space left on device writing annotations/shard-00000 and 3 more shard(s) under {run_dir}; "
            f"free space and run `oval resume {run_dir}`"
        ]
        status = json.loads(runner.invoke(app, ["status", str(run_dir), "--json"]).output)
        done = {s["stage"]: (s["done"], s["failed"]) for s in status["stages"]}
        assert done["pools"] == (4, 0) and done["annotate"] == (0, 4)  # the rest of the work is kept
        assert not list(folder.glob(".shard-*"))  # no temp file left eating the space
        ballast.unlink()
        result = runner.invoke(app, ["resume", str(run_dir)])
        assert result.exit_code == 0, result.output
        assert "4 of 4 shards computed" in result.output
        assert digests(run_dir) == digests(reference)


def test_a_read_only_table_folder_stops_the_run_and_resume_finishes_it(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    folder = run_dir / "judgments"
    with _mounted_tmpfs(folder, "size=1m,ro"):
        result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *ARGS])
        assert result.exit_code == 1, result.output
        assert "Traceback" not in result.output
        errors = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and errors[0].startswith(
            "error: read-only file system writing judgments/shard-00000 and 3 more shard(s)"
        )
        assert errors[0].endswith(f"make it writable and run `oval resume {run_dir}`")
    result = runner.invoke(app, ["resume", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert digests(run_dir) == digests(reference)


def test_broken_markers_are_recomputed_with_a_line_naming_the_file(reference, demo_root, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    (run_dir / marker_file("judgments", 1)).write_text("[1, 2, 3]")
    (run_dir / marker_file("pools", 2)).write_text('{"version": 1, "table": "pools", "shard_id": 2}')
    path = run_dir / marker_file("objects", 3)
    path.write_bytes(path.read_bytes()[:50])  # torn
    status = runner.invoke(app, ["status", str(run_dir)])
    assert status.exit_code == 1 and "Traceback" not in status.output
    assert "corrupt judgments/shard-00001" in status.output
    result = runner.invoke(app, ["resume", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert f"recomputing judgments/shard-00001: {run_dir / marker_file('judgments', 1)}: not a commit marker" in (
        result.output
    )
    assert "recomputing pools/shard-00002:" in result.output and "fingerprint: Field required" in result.output
    assert "recomputing objects/shard-00003:" in result.output and "not valid JSON" in result.output
    assert digests(run_dir) == digests(reference)
    assert _complete(run_dir)
