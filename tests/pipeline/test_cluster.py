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

import boto3
import duckdb
import pytest

RAY = Path(sys.executable).parent / "ray"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(s3, tmp_path):
    """Two Ray nodes, each started in a working directory of its own, with the S3 settings in their
    environment as a cluster's nodes would have them."""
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
        for name, cmd in (("head", head), ("worker", worker)):
            cwd = tmp_path / f"node-{name}"
            cwd.mkdir()
            subprocess.run(cmd, check=True, capture_output=True, env=env, timeout=120, cwd=cwd)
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


def _s3_objects(prefix: str) -> dict[str, str]:
    """ETag of every data object under `prefix` (outside `_commits/`), keyed by its path below it."""
    client = boto3.client("s3")
    bucket, _, key = prefix.removeprefix("s3://").partition("/")
    out = {}
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=key + "/"):
        for obj in page.get("Contents", []):
            rel = obj["Key"][len(key) + 1 :]
            if rel.endswith(".parquet") and not rel.startswith("_commits/"):
                out[rel] = obj["ETag"]
    return out


def test_a_cluster_that_shares_nothing_but_s3_labels_the_same_bytes(cluster, ray_session, demo_root, tmp_path):
    """Dataset and run directory on the S3 server only; driver and nodes each in their own working directory,
    so a hidden dependence on a shared local path fails. The objects equal a local instance's run."""
    from typer.testing import CliRunner

    from oval.cli.main import app

    address, env = cluster
    client = boto3.client("s3")
    client.create_bucket(Bucket="oval-cluster")
    for path in sorted(Path(demo_root, "images").rglob("*.png"))[:8]:
        client.upload_file(str(path), "oval-cluster", f"images/{path.relative_to(Path(demo_root, 'images'))}")
    root, run_dir = "s3://oval-cluster/images", "s3://oval-cluster/runs/cluster"
    args = ["label", "folder", "--root", root, "--run-dir", run_dir, "--shard-size", "2"]
    driver = tmp_path / "driver"
    driver.mkdir()
    cmd = [sys.executable, "-m", "oval.cli.main", *args, "--ray-address", address]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=driver)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "4 of 4 shards computed" in result.stdout
    assert not any(driver.iterdir()), list(driver.iterdir())  # nothing written beside the driver
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=driver)
    assert again.returncode == 0 and "0 of 4 shards computed" in again.stdout, again.stdout[-2000:]
    local = CliRunner().invoke(app, ["label", "folder", "--root", root, "--run-dir", f"{run_dir}-local", *args[6:]])
    assert local.exit_code == 0, local.output
    objects = _s3_objects(run_dir)
    assert sum(k.startswith("annotations/") for k in objects) == 4
    assert objects == _s3_objects(f"{run_dir}-local")
