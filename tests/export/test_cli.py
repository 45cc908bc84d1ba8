"""`oval models export yoloe|sam` as a user runs it: checkpoints in, ONNX files and models.yaml out."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from oval.adapters.real.vision import SamSegmentor, YoloeDetector
from oval.config import ModelsConfig, load_models_config
from oval.export.onnx_meta import read_metadata
from tests.reference_models import (
    CONF,
    NAMES,
    match_detections,
    need_export_extra,
    random_yoloe,
    scene,
    ultralytics_detections,
)

pytestmark = pytest.mark.reference


def _oval(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "oval.cli.main", *args], capture_output=True, text=True, cwd=cwd, timeout=600
    )


@pytest.fixture(scope="module")
def yoloe_checkpoint(tmp_path_factory):
    """A random YOLOE saved as a checkpoint (as ultralytics saves one), with its text embeddings as .npz."""
    need_export_extra()
    model = random_yoloe(seed=1)
    folder = tmp_path_factory.mktemp("yoloe-checkpoint")
    checkpoint = folder / "yoloe-11n-seg.pt"
    model.save(str(checkpoint))
    model.model.pt_path = str(checkpoint)  # the embeddings file names the checkpoint's model
    embeddings = model.save_prompt_embeddings(folder / "embeddings.npz")
    (folder / "vocabulary.txt").write_text("\n".join(NAMES) + "\n")
    return checkpoint, embeddings, folder / "vocabulary.txt"


def test_export_yoloe_writes_the_onnx_and_the_models_fragment(yoloe_checkpoint, tmp_path):
    checkpoint, embeddings, vocab = yoloe_checkpoint
    out = tmp_path / "models"
    result = _oval(
        "models", "export", "yoloe", "--checkpoint", str(checkpoint), "--vocabulary", str(vocab),
        "--embeddings", str(embeddings), "--out", str(out),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert f"({len(NAMES)} classes, input [1, 3, 640, 640], text embeddings: file embeddings.npz)" in result.stdout
    models = ModelsConfig.model_validate(load_models_config(str(out / "models.yaml")))
    assert models.detector.path == str(out / "yoloe-11n-seg.onnx")
    detector = YoloeDetector(models.detector.model_copy(update={"providers": ["CPUExecutionProvider"]}))
    detector._load()
    record = read_metadata(detector._session.get_modelmeta().custom_metadata_map)
    assert (
        detector.names == NAMES
        and record["checkpoint"] == "yoloe-11n-seg.pt"
        and len(record["checkpoint_sha256"]) == 64
    )
    # The checkpoint's network (ultralytics saves it in half precision): the detections of ultralytics itself.
    from oval.export.yoloe import load_yoloe

    reloaded = load_yoloe(checkpoint)
    reloaded.load_prompt_embeddings(embeddings)
    image = scene((968, 1296), 0)
    pairs, missing, extra = match_detections(ultralytics_detections(reloaded, image), detector.detect([image])[0])
    assert (
        len(pairs) > 0
        and all(abs(r["score"] - CONF) < 1e-4 for r in missing)
        and all(abs(d.score - CONF) < 1e-4 for d in extra)
    )
    # Checked by the same command a user runs.
    check = _oval("check-models", "--config", str(out / "models.yaml"))
    assert check.returncode == 0, check.stdout + check.stderr
    assert check.stdout.startswith("detector   ok")


def test_export_yoloe_refuses_embeddings_of_another_vocabulary(yoloe_checkpoint, tmp_path):
    checkpoint, embeddings, _ = yoloe_checkpoint
    (tmp_path / "other.txt").write_text("cat\ndog\n")
    result = _oval(
        "models", "export", "yoloe", "--checkpoint", str(checkpoint), "--vocabulary", str(tmp_path / "other.txt"),
        "--embeddings", str(embeddings), "--out", str(tmp_path / "m"),
    )  # fmt: skip
    assert result.returncode == 2
    assert "embeddings are for 6 other class names, not the vocabulary" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "m" / "yoloe-11n-seg.onnx").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["yoloe", "--checkpoint", "absent.pt"], "absent.pt: no such checkpoint"),
        (["yoloe", "--checkpoint", "notes.txt"], "notes.txt: not a .pt checkpoint"),
        (["yoloe", "--checkpoint", "notes.pt"], "notes.pt: not a YOLOE checkpoint ultralytics can load"),
        (["yoloe", "--checkpoint", "absent.pt", "--imgsz", "650"], "--imgsz 650: must be a multiple of 32"),
        (["sam", "--checkpoint", "absent.pth", "--model-type", "vit_x"], "unknown SAM model type 'vit_x'"),
        (["sam", "--checkpoint", "absent.pth", "--model-type", "vit_b"], "absent.pth: no such checkpoint"),
        (["sam", "--checkpoint", "notes.txt", "--model-type", "vit_b"], "notes.txt: cannot load as a SAM checkpoint"),
    ],
)
def test_export_errors_name_the_file_and_the_problem(tmp_path, args, message):
    (tmp_path / "notes.txt").write_text("not a model\n")
    (tmp_path / "notes.pt").write_text("not a model\n")
    result = _oval("models", "export", *args, "--out", "m", cwd=tmp_path)
    assert result.returncode == 2, result.stdout
    assert message in result.stderr and "Traceback" not in result.stderr


def test_export_sam_writes_both_graphs_and_joins_the_fragment(tmp_path):
    """A vit_b-shaped checkpoint with random weights, through the command; the fragment keeps the detector."""
    need_export_extra()
    import torch
    from segment_anything import sam_model_registry

    torch.manual_seed(0)
    checkpoint = tmp_path / "sam_vit_b_random.pth"
    torch.save(sam_model_registry["vit_b"]().state_dict(), checkpoint)
    out = tmp_path / "models"
    out.mkdir()
    (out / "models.yaml").write_text("detector:\n  path: yoloe.onnx\n")
    result = _oval(
        "models", "export", "sam", "--checkpoint", str(checkpoint), "--model-type", "vit_b", "--out", str(out)
    )
    assert result.returncode == 0, result.stderr
    data = load_models_config(str(out / "models.yaml"))
    assert data["detector"]["path"] == str(out / "yoloe.onnx")
    assert data["segmentor"] == {
        "encoder": str(out / "sam_vit_b_encoder.onnx"),
        "decoder": str(out / "sam_vit_b_decoder.onnx"),
    }
    segmentor = SamSegmentor(
        ModelsConfig.model_validate(data).segmentor.model_copy(update={"providers": ["CPUExecutionProvider"]})
    )
    prepared = segmentor.prepare(scene((480, 640), 1))
    decoded = segmentor.decode(prepared, (320, 240))
    assert decoded.logits.shape == (480, 640) and 1 <= decoded.token <= 3
    record = read_metadata(segmentor._decoder.get_modelmeta().custom_metadata_map)
    assert record["model_type"] == "vit_b" and record["return_single_mask"] is False and record["part"] == "decoder"
    assert json.loads(json.dumps(record))["checkpoint"] == "sam_vit_b_random.pth"
