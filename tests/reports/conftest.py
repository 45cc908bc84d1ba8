"""The demo golden set (12 images of the shared demo run), made once for the report tests."""

import pytest
from typer.testing import CliRunner

from oval.cli.main import app


@pytest.fixture(scope="session")
def golden(demo_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("golden") / "demo"
    args = ["golden", "demo", "--run", str(demo_run), "--out", str(out), "--images", "12"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return out
