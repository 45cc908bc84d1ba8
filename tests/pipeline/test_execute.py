"""How the stages of a run are grouped into Ray worker pools (`resources.fuse`); a Ray task's error."""

import pytest

from oval.config import RunConfig
from oval.pipeline.execute import stage_pools

ALL = ["propose", "anchor", "describe", "judge", "pools", "annotate"]


def _run(**resources) -> RunConfig:
    return RunConfig.model_validate({"dataset": "demo", "root": "r", "run_dir": "d", "resources": resources})


def test_each_stage_has_its_pool_unless_fused_into_the_one_before():
    assert stage_pools(_run(), ALL) == [[name] for name in ALL]
    fused = _run(fuse=["anchor", "judge", "pools", "annotate"])
    assert stage_pools(fused, ALL) == [["propose", "anchor"], ["describe", "judge", "pools", "annotate"]]
    assert stage_pools(_run(fuse=["pools"]), ALL) == [
        ["propose"],
        ["anchor"],
        ["describe"],
        ["judge", "pools"],
        ["annotate"],
    ]


def test_a_run_that_starts_at_a_fused_stage_runs_it_in_the_pool_it_joins():
    fused = _run(fuse=["judge", "pools"], describe={"concurrency": 3, "num_cpus": 1.0})
    assert stage_pools(fused, ["judge", "pools", "annotate"]) == [["judge", "pools"], ["annotate"]]
    assert [fused.resources.pool_of(name) for name in ("judge", "pools", "annotate")] == [
        "describe",
        "describe",
        "annotate",
    ]
    assert fused.resources.pool("pools").concurrency == 3 and fused.resources.pool("annotate").concurrency == 1


def _refuse(path: str) -> None:
    raise FileNotFoundError(f"{path}: the compaction changed since `oval mix` planned this mixture")


def _double(n: int) -> int:
    return 2 * n


def test_a_task_s_own_error_reaches_the_driver_as_itself(ray_session):
    """A command prints a task's error in one line (`fail`), not Ray's wrapper with the worker's traceback;
    that stays reachable as the error's cause."""
    import ray

    from oval.pipeline.execute import run_tasks

    assert list(run_tasks(_double, {"a": (1,), "b": (2,)}, num_cpus=0.5)) == [("a", 2), ("b", 4)]
    with pytest.raises(FileNotFoundError) as caught:
        list(run_tasks(_refuse, {"x": ("runs/x/_commits/compacted.json",)}, num_cpus=0.5))
    assert (
        str(caught.value)
        == "runs/x/_commits/compacted.json: the compaction changed since `oval mix` planned this mixture"
    )
    assert isinstance(caught.value.__cause__, ray.exceptions.RayTaskError)


def test_a_stage_worker_runs_opencv_on_the_cpus_it_reserved(tmp_path):
    """Ray sets OMP_NUM_THREADS for its workers, which OpenCV's pthreads backend ignores: left alone, every
    worker's OpenCV would use all of the node's cores."""
    import cv2

    from oval.pipeline.execute import _StageActor

    before = cv2.getNumThreads()
    try:
        for resources, threads in (({}, 1), ({"anchor": {"num_cpus": 3.0}}, 3), ({"anchor": {"num_cpus": 1.5}}, 1)):
            run = RunConfig.model_validate(
                {"dataset": "demo", "root": str(tmp_path), "run_dir": str(tmp_path / "run"), "resources": resources}
            )
            cv2.setNumThreads(8)
            _StageActor(["anchor"], run.model_dump_json(), {}, False, None)
            assert cv2.getNumThreads() == threads, resources
    finally:
        cv2.setNumThreads(before)


def test_a_ray_address_nothing_answers_at_is_refused_at_once_and_one_that_listens_is_not():
    import socket

    from oval.pipeline.execute import RayUnreachable, check_reachable
    from tests.s3_server import free_port

    port = free_port()
    with pytest.raises(
        RayUnreachable, match=rf"^Ray at 127\.0\.0\.1:{port}: nothing answers there \(Connection refused\)"
    ):
        check_reachable(f"127.0.0.1:{port}")
    with pytest.raises(RayUnreachable, match=rf"^Ray at ray://127\.0\.0\.1:{port}: "):
        check_reachable(f"ray://127.0.0.1:{port}")  # Ray Client's address
    with socket.create_server(("127.0.0.1", 0)) as listening:
        check_reachable(f"127.0.0.1:{listening.getsockname()[1]}")
    check_reachable("auto")  # left to Ray, as any address that is not host:port


def test_label_with_a_ray_address_nothing_answers_at_stops_before_starting_anything(demo_root, tmp_path):
    """ray.init retried it for minutes, its warnings in the run's Ray log, while the bars stood at zero."""
    import subprocess
    import sys

    from tests.s3_server import free_port

    port = free_port()
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir",
           str(tmp_path / "run"), "--limit", "4", "--ray-address", f"127.0.0.1:{port}"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"error: Ray at 127.0.0.1:{port}: nothing answers there (Connection refused); start Ray on that machine "
        f"(`ray start --head --port={port}`), or give another address with --ray-address"
    ]
    # The run keeps the address it was given, and `oval resume --ray-address` runs it somewhere else.
    resume = [sys.executable, "-m", "oval.cli.main", "resume", str(tmp_path / "run")]
    resumed = subprocess.run(resume, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 2 and f"Ray at 127.0.0.1:{port}: nothing answers" in resumed.stderr
    other = free_port()
    resumed = subprocess.run([*resume, "--ray-address", f"127.0.0.1:{other}"], capture_output=True, text=True,
                             timeout=120)  # fmt: skip
    assert resumed.returncode == 2 and f"Ray at 127.0.0.1:{other}: nothing answers" in resumed.stderr


def _progress_boards() -> int:
    """Board actors alive in this session's Ray: their worker's parent is the raylet this process started
    (another Ray on the machine, such as a second test run, has its own)."""
    import os

    import psutil

    count = 0
    for p in psutil.process_iter(["cmdline", "ppid"]):
        if (p.info["cmdline"] or [""])[0] != "ray::ProgressBoard":
            continue
        try:
            count += psutil.Process(p.info["ppid"]).ppid() == os.getpid()
        except psutil.NoSuchProcess:
            pass
    return count


def test_a_run_on_a_ray_that_outlives_it_leaves_no_actor_behind(ray_session, demo_root, tmp_path):
    """The live progress's board actor ends with its run: on a Ray that stays up (a cluster, this session)
    each run had left one more worker process, 140 MB each."""
    import time

    from typer.testing import CliRunner

    from oval.cli.main import app

    before = _progress_boards()
    for n in range(2):
        args = ["label", "demo", "--root", demo_root, "--run-dir", str(tmp_path / f"r{n}"), "--limit", "4"]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
    deadline = time.monotonic() + 20
    while _progress_boards() > before and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _progress_boards() == before
