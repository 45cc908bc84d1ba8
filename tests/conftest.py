"""Shared fixtures: one local Ray instance per test session, and a small demo dataset."""

from __future__ import annotations

import logging
import os
import tempfile

import pytest

from oval.datasets.demo import ensure_demo_dataset

TINY_DEMO_IMAGES = 24
# ultralytics keeps a settings file in the user's config folder; tests leave the user's home alone.
os.environ.setdefault("YOLO_CONFIG_DIR", tempfile.mkdtemp(prefix="oval-tests-ultralytics-"))


@pytest.fixture(scope="session")
def s3():
    """A real S3 protocol server (moto's) on loopback that counts its requests (`tests/s3_server.py`),
    reached through the standard AWS settings only.

    Started before Ray, so the local Ray workers inherit the same settings, as a cluster node would have
    them in its environment."""
    from tests.s3_server import S3Server

    server = S3Server().start()
    settings = server.settings()
    saved = {k: os.environ.get(k) for k in settings}
    os.environ.update(settings)
    yield server
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    server.stop()


@pytest.fixture(scope="session")
def s3_server(s3) -> str:
    """The endpoint URL of the session's S3 server."""
    return s3.url


@pytest.fixture(scope="session")
def ray_session(s3_server):
    import ray

    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.ERROR,
        _node_ip_address="127.0.0.1",
        configure_logging=True,
    )
    for name in ("ray", "ray.data"):
        logging.getLogger(name).setLevel(logging.ERROR)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory: pytest.TempPathFactory) -> str:
    root = str(tmp_path_factory.mktemp("demo"))
    return ensure_demo_dataset(root, TINY_DEMO_IMAGES)


@pytest.fixture(scope="session")
def demo_run(ray_session, demo_root, tmp_path_factory):
    """A labeled 24-image sparse demo run, shared by report and mixture tests."""
    from typer.testing import CliRunner

    from oval.cli.main import app

    run_dir = tmp_path_factory.mktemp("shared-run") / "demo-sparse"
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--shard-size", "8"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return run_dir


@pytest.fixture(scope="session")
def demo_images(demo_root: str):
    from oval.datasets.demo.generate import generate_image

    return [generate_image(i)[1] for i in range(6)]


@pytest.fixture(scope="session")
def reference_exports(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The random-weight YOLOE and SAM of tests/reference_models.py and their ONNX exports by OVAL's own export
    code, built once per session (about 5 s): {"yoloe": (model, path), "sam": (model, encoder, decoder)}."""
    from tests.reference_models import NAMES, need_export_extra, random_yoloe, small_sam

    need_export_extra()
    from oval.export.sam import export_sam
    from oval.export.yoloe import export_yoloe

    out = tmp_path_factory.mktemp("reference-exports")
    yoloe = random_yoloe()
    path = export_yoloe(yoloe, NAMES, out, name="yoloe-11n-seg-random")
    sam = small_sam()
    encoder, decoder = export_sam(sam, out, name="sam-small-random")
    return {"yoloe": (yoloe, path), "sam": (sam, encoder, decoder)}


@pytest.fixture(scope="session")
def golden(demo_run, tmp_path_factory):
    """The demo golden set (12 images of the shared demo run), for the report and ablation tests."""
    from typer.testing import CliRunner

    from oval.cli.main import app

    out = tmp_path_factory.mktemp("golden") / "demo"
    args = ["golden", "demo", "--run", str(demo_run), "--out", str(out), "--images", "12"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return out
