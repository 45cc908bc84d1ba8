"""`oval check-models` on models that are not there yet: one line each, saying what to run."""

from __future__ import annotations

import yaml
from typer.testing import CliRunner

from oval.cli.main import app


def test_a_missing_onnx_file_is_named_with_the_export_that_writes_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = {
        "detector": {"path": "models/yoloe-11l-seg.onnx"},
        "segmentor": {"encoder": "models/sam_vit_h_encoder.onnx", "decoder": "models/sam_vit_h_decoder.onnx"},
    }
    (tmp_path / "models.yaml").write_text(yaml.safe_dump(config))
    result = CliRunner().invoke(app, ["check-models", "--config", "models.yaml"])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if " FAIL " in line]
    assert lines == [
        "detector   FAIL FileNotFoundError: models/yoloe-11l-seg.onnx: no such file; `oval models export yoloe "
        "--checkpoint yoloe-11l-seg.pt --out DIR` writes it and the models.yaml entry naming it",
        "segmentor  FAIL FileNotFoundError: models/sam_vit_h_encoder.onnx: no such file; `oval models export sam "
        "--checkpoint sam_vit_h_4b8939.pth --model-type vit_h --out DIR` writes it and the models.yaml entry "
        "naming it",
    ]
