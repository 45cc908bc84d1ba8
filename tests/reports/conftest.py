"""A labeled demo run shared by the report tests."""

from pathlib import Path

import pytest
from typer.testing import CliRunner

from oval.cli.main import app


@pytest.fixture(scope="session")
def demo_run(ray_session, demo_root, tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("reports") / "demo-sparse"
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--shard-size", "8"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return run_dir
