"""A real two-node Ray cluster on this machine (`ray start --head` plus a worker node), and a label job on it."""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import duckdb
import pytest

RAY = Path(sys.executable).parent / "ray"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster():
    # A short private temp dir: Ray's socket paths must stay short, and it lets us stop only this cluster
    # (`ray stop` would also stop the test session's own instance).
    temp = tempfile.mkdtemp(prefix="ovr", dir="/tmp")
    port = _free_port()
    # Token authentication, as a shared cluster should run (and Ray's default for new clusters).
    env = {**os.environ, "RAY_DEDUP_LOGS": "0", "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    head = [str(RAY), "start", "--head", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp}", *common]
    worker = [str(RAY), "start", f"--address=127.0.0.1:{port}", *common]
    try:
        subprocess.run(head, check=True, capture_output=True, env=env, timeout=120)
        subprocess.run(worker, check=True, capture_output=True, env=env, timeout=120)
        yield f"127.0.0.1:{port}", env
    finally:
        subprocess.run(["pkill", "-9", "-f", temp], capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)


def test_label_runs_on_an_existing_two_node_cluster(cluster, demo_root, tmp_path):
    address, env = cluster
    run_dir = tmp_path / "run"
    nodes = subprocess.run(
        [
            sys.executable,
            "-c",
            f"import ray; ray.init(address='{address}', log_to_driver=False); "
            "print(sum(n['Alive'] for n in ray.nodes()))",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert nodes.stdout.strip().splitlines()[-1] == "2", nodes.stderr[-2000:]
    cmd = [
        sys.executable,
        "-m",
        "oval.cli.main",
        "label",
        "demo",
        "--root",
        demo_root,
        "--run-dir",
        str(run_dir),
        "--limit",
        "8",
        "--shard-size",
        "2",
        "--ray-address",
        address,
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "8 (8 with objects, 0 failed)" in result.stdout
    rows = duckdb.sql(f"select count(*) from '{run_dir}/annotations/*.parquet'").fetchall()[0][0]
    assert rows >= 8
