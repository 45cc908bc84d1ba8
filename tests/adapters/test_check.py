"""Models that are not there yet: `oval check-models` and `oval label` say so in one line, and what to run."""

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
        "detector   FAIL ModelFileMissing: models/yoloe-11l-seg.onnx: model file not found (No such file or "
        "directory); `oval models export yoloe --checkpoint yoloe-11l-seg.pt --out DIR` writes it and the models.yaml "
        "entry naming it",
        "segmentor  FAIL ModelFileMissing: models/sam_vit_h_encoder.onnx: model file not found (No such file or "
        "directory); `oval models export sam --checkpoint sam_vit_h_4b8939.pth --model-type vit_h --out DIR` writes "
        "it and the models.yaml entry naming it",
    ]


def test_a_label_run_naming_a_missing_model_file_stops_with_one_line_and_leaves_no_run(tmp_path, demo_root):
    """The file was met as a fault of the machine: exit 2 with a traceback written into a new run directory
    that then stayed behind."""
    config = {"detector": {"path": str(tmp_path / "models" / "yoloe-11l-seg.onnx")}}
    (tmp_path / "models.yaml").write_text(yaml.safe_dump(config))
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(tmp_path / "run"), "--limit", "4"]
    result = CliRunner().invoke(app, [*args, "--adapters", "real", "--models-config", str(tmp_path / "models.yaml")])
    assert result.exit_code == 2, result.output
    assert result.output.splitlines() == [
        f"error: {tmp_path}/models/yoloe-11l-seg.onnx: model file not found (No such file or directory); "
        "`oval models export yoloe --checkpoint yoloe-11l-seg.pt --out DIR` writes it and the models.yaml entry "
        "naming it"
    ]
    assert not (tmp_path / "run").exists()
