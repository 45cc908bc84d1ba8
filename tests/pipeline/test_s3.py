"""A run whose dataset and run directory are both on S3 (a real S3 protocol server on loopback)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import boto3
import pyarrow.fs as pafs
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from oval.cli.main import app
from oval.paths import filesystem_for
from oval.rundir.layout import marker_shard

runner = CliRunner()
BUCKET = "oval-test"
ARGS = ["--shard-size", "4"]


def _s3_digests(uri: str) -> dict[str, str]:
    """sha256 of every data object (Parquet outside `_commits/`) under a run, keyed by its path inside the run."""
    fs, base = filesystem_for(uri)
    infos = fs.get_file_info(pafs.FileSelector(base, recursive=True))
    out = {}
    for info in sorted(infos, key=lambda i: i.path):
        rel = info.path[len(base) + 1 :]
        if info.type == pafs.FileType.File and rel.endswith(".parquet") and not rel.startswith("_commits/"):
            with fs.open_input_stream(info.path) as f:
                out[rel] = hashlib.sha256(f.read()).hexdigest()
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
    env = {**os.environ, "OVAL_LEASE_TTL": "6"}  # the killed driver's lease then blocks the next one for 6 s
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while _markers(run_dir) < 10 and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = time.time()
    assert _markers(run_dir) < 4 * 7, "the run finished before it could be killed"
    refused = runner.invoke(app, ["resume", run_dir])
    assert refused.exit_code == 2 and "another oval driver holds this run directory" in refused.output
    time.sleep(max(0.0, killed_at + 6.5 - time.time()))  # its lease has expired: nobody renews it
    result = runner.invoke(app, ["resume", run_dir])
    assert result.exit_code == 0, result.output
    assert _s3_digests(run_dir) == _s3_digests(s3_run)


def test_a_second_driver_on_the_same_s3_run_is_refused(ray_session, s3_images):
    run_dir = f"s3://{BUCKET}/runs/busy"
    cmd = [sys.executable, "-m", "oval.cli.main", "label", "folder", "--root", s3_images, "--run-dir", run_dir, *ARGS]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        fs, base = filesystem_for(run_dir)
        deadline = time.time() + 120
        while fs.get_file_info(f"{base}/_commits/lease.json").type != pafs.FileType.File and time.time() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, "the first driver ended before the second could start"
        second = _label(s3_images, run_dir)
        assert second.exit_code == 2, second.output
        assert f"error: {run_dir.removeprefix('s3://')}" not in second.output  # the URI as the user wrote it
        assert f"error: {run_dir}: another oval driver holds this run directory" in second.output
        assert proc.wait(timeout=180) == 0  # the first driver was not disturbed
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert fs.get_file_info(f"{base}/_commits/lease.json").type == pafs.FileType.NotFound  # released


def test_reports_read_a_run_on_s3_through_verified_local_copies(s3_run, tmp_path, monkeypatch):
    monkeypatch.setenv("OVAL_CACHE", str(tmp_path / "cache"))
    from oval.reports import runs

    runs._CACHES.clear()
    stats = runner.invoke(app, ["report", "stats", s3_run])
    assert stats.exit_code == 0, stats.output
    fs, base = filesystem_for(s3_run)
    with fs.open_input_stream(f"{base}/reports/stats.json") as f:
        report = json.loads(f.read())
    objects = sum(pq.read_table(f"{base}/annotations/shard-{s:05d}.parquet", filesystem=fs).num_rows for s in range(4))
    assert report["rows"][0]["total"] == objects and report["rows"][0]["frames"] == 16
    copies = list((tmp_path / "cache" / "verified").rglob("*.parquet"))
    # The run ended by compacting: its frames and annotations as one file each, named by their sha256.
    compacted = [f"{base}/_compacted/{t}/part-00000.parquet" for t in ("frames", "annotations")]
    assert sorted(p.stem for p in copies) == sorted(
        hashlib.sha256(fs.open_input_file(c).read()).hexdigest() for c in compacted
    )
    assert all(hashlib.sha256(p.read_bytes()).hexdigest() == p.stem for p in copies)
    leakage = runner.invoke(app, ["report", "leakage", s3_run, "--exclude", str(_exclusions(tmp_path))])
    assert leakage.exit_code == 0, leakage.output
    assert "no leakage" in leakage.output


def _exclusions(tmp_path: Path) -> Path:
    path = tmp_path / "exclude.txt"
    path.write_text("scene999\n")
    return path


def test_a_mixture_from_a_run_on_s3_is_written_to_s3(s3_run):
    out = f"s3://{BUCKET}/mixtures/a"
    result = runner.invoke(app, ["mix", s3_run, "--out", out])
    assert result.exit_code == 0, result.output
    fs, base = filesystem_for(out)
    with fs.open_input_stream(f"{base}/manifest.json") as f:
        manifest = json.loads(f.read())
    # The run's 4 small annotations shards make one mixture shard (objects_per_shard groups them).
    files = fs.get_file_info(pafs.FileSelector(f"{base}/examples"))
    assert [f.base_name for f in files] == ["shard-00000.parquet"]
    examples = pq.read_table(files[0].path, filesystem=fs).num_rows
    assert manifest["stats"]["examples"] == examples > 0
    with fs.open_input_stream(f"{base}/conversations/shard-00000.jsonl") as f:
        first = json.loads(f.read().splitlines()[0])
    assert manifest["image_root"] == f"s3://{BUCKET}/images"  # where the run read its images
    assert not first["image"].startswith("s3://") and fs.get_file_info(f"{BUCKET}/images/{first['image']}").size > 0
    stats = runner.invoke(app, ["mix", "stats", out])
    assert stats.exit_code == 0, stats.output
    again = runner.invoke(app, ["mix", s3_run, "--out", out])
    assert again.exit_code == 0 and "(0 computed" in again.output


def test_the_html_view_of_a_run_on_s3_draws_its_images_and_is_written_beside_it(s3_run, tmp_path, monkeypatch):
    monkeypatch.setenv("OVAL_CACHE", str(tmp_path / "cache"))
    result = runner.invoke(app, ["report", "view", s3_run, "--images", "4"])
    assert result.exit_code == 0, result.output
    fs, base = filesystem_for(s3_run)
    with fs.open_input_stream(f"{base}/reports/view.html") as f:
        page = f.read().decode()
    assert page.count("data:image/") >= 4 and "4 sample images" in page


def test_a_coco_export_of_a_run_on_s3_is_written_to_s3_and_read_by_pycocotools(s3_run, tmp_path):
    from pycocotools.coco import COCO

    out = f"s3://{BUCKET}/exports/labels.json"
    result = runner.invoke(app, ["export", "coco", s3_run, "--out", out, "--verdict", "all", "--masks"])
    assert result.exit_code == 0, result.output
    assert f"-> {out} (file_name relative to s3://{BUCKET}/images)" in result.output
    fs, base = filesystem_for(out)
    local = tmp_path / "labels.json"
    with fs.open_input_stream(base) as f:
        local.write_bytes(f.read())
    coco = COCO(str(local))
    objects = int(result.output.split(" objects on ")[0])
    assert len(coco.getAnnIds()) == objects > 0 and all("segmentation" in a for a in coco.dataset["annotations"])
    assert coco.dataset["info"]["image_root"] == f"s3://{BUCKET}/images"


def test_a_missing_bucket_is_one_line_not_a_traceback(ray_session, s3_images):
    result = _label(s3_images, "s3://no-such-bucket/runs/x")
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: s3://no-such-bucket/runs/x: ") and "Traceback" not in result.output


def test_a_dataset_root_that_cannot_be_listed_is_named_and_leaves_no_run(ray_session, tmp_path, monkeypatch):
    """An S3 endpoint nothing answers at, for the dataset's storage, not the run's: the line had named the
    run directory, and the run directory it had just made stayed behind with a traceback in it."""
    from tests.s3_server import free_port

    monkeypatch.setenv("AWS_ENDPOINT_URL", f"http://127.0.0.1:{free_port()}")
    result = _label("s3://unreachable/images", str(tmp_path / "run"))
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: dataset 'folder': cannot list s3://unreachable/images: "), result.output
    assert "Traceback" not in result.output and len(result.output.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def _requests_of(s3, *args: str) -> dict[str, int]:
    s3.reset()
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return s3.snapshot()


def test_a_rerun_and_status_on_s3_cost_the_same_requests_for_4_and_16_shards(s3, ray_session, s3_images):
    """Listings and the marker index, never one request per marker or file when nothing changed."""
    costs = []
    for name, size in (("four", "4"), ("sixteen", "1")):
        run_dir = f"s3://{BUCKET}/runs/{name}"
        assert _label(s3_images, run_dir, "--shard-size", size).exit_code == 0  # the last --shard-size wins
        rerun = _requests_of(s3, "label", "folder", "--root", s3_images, "--run-dir", run_dir, "--shard-size", size)
        status = _requests_of(s3, "status", run_dir)
        costs.append((rerun, status))
    (rerun4, status4), (rerun16, status16) = costs
    for kind in ("GET", "HEAD", "LIST"):
        assert rerun16.get(kind, 0) == rerun4.get(kind, 0), (rerun4, rerun16)
        assert status16.get(kind, 0) == status4.get(kind, 0), (status4, status16)
    # 16 shards x 7 tables = 112 markers and 16 x 13 data files: none of them is read or HEADed.
    assert rerun16.get("GET", 0) + rerun16.get("HEAD", 0) < 30, rerun16


def _copy_run(source: str, dest: str) -> None:
    client = boto3.client("s3")
    src, dst = source.removeprefix(f"s3://{BUCKET}/"), dest.removeprefix(f"s3://{BUCKET}/")
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=BUCKET, Prefix=src + "/"):
        for obj in page.get("Contents", []):
            key = dst + obj["Key"][len(src) :]
            client.copy_object(Bucket=BUCKET, Key=key, CopySource={"Bucket": BUCKET, "Key": obj["Key"]})


def test_a_marker_or_file_changed_on_s3_is_never_taken_from_the_index(s3_run, s3_images):
    run_dir = f"s3://{BUCKET}/runs/tampered"
    _copy_run(s3_run, run_dir)  # the same bytes, so the same ETags: the copied index is valid for it
    fs, base = filesystem_for(run_dir)
    client = boto3.client("s3")
    key = f"{base.split('/', 1)[1]}/_commits/annotations/shard-00000.json"
    marker = json.loads(client.get_object(Bucket=BUCKET, Key=key)["Body"].read())
    client.put_object(Bucket=BUCKET, Key=key, Body=json.dumps({**marker, "fingerprint": "0" * 16}).encode())
    data_key = f"{base.split('/', 1)[1]}/pools/shard-00001.parquet"
    data = client.get_object(Bucket=BUCKET, Key=data_key)["Body"].read()
    client.put_object(Bucket=BUCKET, Key=data_key, Body=data[:-9] + bytes(b ^ 1 for b in data[-9:]))  # same size
    status = runner.invoke(app, ["status", run_dir])
    assert status.exit_code == 1, status.output
    assert "config, code or model changed" in status.output  # the rewritten marker, not the indexed one
    resumed = _label(s3_images, run_dir)
    assert resumed.exit_code == 0, resumed.output
    assert "recomputing pools/shard-00001: pools/shard-00001.parquet does not match its sha256" in resumed.output
    assert _s3_digests(run_dir) == _s3_digests(s3_run)


def test_a_golden_set_is_exported_from_a_run_on_s3_with_its_overlays(s3_run, tmp_path, monkeypatch):
    monkeypatch.setenv("OVAL_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "golden"
    result = runner.invoke(app, ["golden", "export", s3_run, "--out", str(out), "--images", "4"])
    assert result.exit_code == 0, result.output
    rows = (out / "golden.csv").read_text().splitlines()
    assert len(rows) > 4 and rows[0].startswith(("image_id", "object_id", "run"))
    overlays = sorted(out.rglob("*.jpg"))
    assert len(overlays) == 4 and all(p.stat().st_size > 1000 for p in overlays)  # drawn from the S3 images
