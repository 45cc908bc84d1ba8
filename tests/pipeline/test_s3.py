"""A run whose dataset and run directory are both on S3 (a real S3 protocol server on loopback)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import boto3
import pyarrow.fs as pafs
import pytest
from typer.testing import CliRunner

from oval.cli.main import app
from oval.paths import filesystem_for
from oval.rundir.layout import marker_shard

runner = CliRunner()
BUCKET = "oval-test"
ARGS = ["--shard-size", "4"]


def _s3_digests(uri: str) -> dict[str, str]:
    """sha256 of every Parquet object under a run, keyed by its path inside the run."""
    fs, base = filesystem_for(uri)
    infos = fs.get_file_info(pafs.FileSelector(base, recursive=True))
    out = {}
    for info in sorted(infos, key=lambda i: i.path):
        if info.type == pafs.FileType.File and info.path.endswith(".parquet"):
            with fs.open_input_stream(info.path) as f:
                out[info.path[len(base) + 1 :]] = hashlib.sha256(f.read()).hexdigest()
    return out


def _markers(uri: str) -> int:
    fs, base = filesystem_for(uri)
    infos = fs.get_file_info(pafs.FileSelector(f"{base}/_commits", recursive=True, allow_not_found=True))
    return sum(1 for i in infos if marker_shard(i.base_name) is not None)


@pytest.fixture(scope="module")
def s3_images(s3_server, demo_root) -> str:
    client = boto3.client("s3", endpoint_url=s3_server)
    client.create_bucket(Bucket=BUCKET)
    images = sorted(Path(demo_root, "images").rglob("*.png"))[:16]
    for path in images:
        client.upload_file(str(path), BUCKET, f"images/{path.relative_to(Path(demo_root, 'images'))}")
    return f"s3://{BUCKET}/images"


def _label(root: str, run_dir: str, *extra: str):
    return runner.invoke(app, ["label", "folder", "--root", root, "--run-dir", run_dir, *ARGS, *extra])


@pytest.fixture(scope="module")
def s3_run(ray_session, s3_images) -> str:
    run_dir = f"s3://{BUCKET}/runs/reference"
    result = _label(s3_images, run_dir)
    assert result.exit_code == 0, result.output
    assert "4 of 4 shards computed" in result.output
    return run_dir


def test_a_run_on_s3_commits_every_table_and_reruns_with_nothing_to_compute(s3_run, s3_images):
    digests = _s3_digests(s3_run)
    assert {k.split("/")[0] for k in digests} >= {"frames", "proposals", "annotations", "errors"}
    assert sum(k.startswith("annotations/") for k in digests) == 4
    again = _label(s3_images, s3_run)
    assert again.exit_code == 0, again.output
    assert "0 of 4 shards computed" in again.output
    assert _s3_digests(s3_run) == digests
    status = runner.invoke(app, ["status", s3_run])
    assert status.exit_code == 0, status.output
    assert "complete, nothing failed" in status.output


def test_a_killed_run_on_s3_resumes_to_the_same_objects(s3_run, s3_images):
    run_dir = f"s3://{BUCKET}/runs/killed"
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "folder", "--root", s3_images, "--run-dir", run_dir, *ARGS]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while _markers(run_dir) < 10 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert _markers(run_dir) < 4 * 7, "the run finished before it could be killed"
    result = runner.invoke(app, ["resume", run_dir])
    assert result.exit_code == 0, result.output
    assert _s3_digests(run_dir) == _s3_digests(s3_run)
