"""YOLOE: a checkpoint plus a vocabulary to a segmentation ONNX with the vocabulary baked in.

ultralytics' own exporter does the work (`set_classes`, then `export(format="onnx")`, which folds the text
embeddings into the classification head); OVAL adds its `oval_export` record to the file's metadata, next to
the `names`, `imgsz` and `stride` ultralytics writes, which `YoloeDetector` reads.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

from oval.export._ultralytics import ultralytics
from oval.export.digest import file_sha256
from oval.export.onnx_meta import add_metadata
from oval.export.vocabulary import vocabulary_sha256

IMGSZ = 640  # YOLOE's training and evaluation size; the export's fixed input is [1, 3, 640, 640]


class ExportError(ValueError):
    """An export that cannot go on, naming the file and the problem."""


def load_yoloe(checkpoint: Path) -> Any:
    """The YOLOE model of a `-seg` checkpoint (yoloe-11s/m/l-seg.pt, yoloe-v8*-seg.pt, yoloe-26*-seg.pt)."""
    if not checkpoint.is_file():
        raise ExportError(f"{checkpoint}: no such checkpoint")
    if checkpoint.suffix != ".pt":  # ultralytics would read any other name as a model YAML or a hub name
        raise ExportError(f"{checkpoint}: not a .pt checkpoint (YOLOE checkpoints are yoloe-*-seg.pt)")
    YOLOE = ultralytics().YOLOE  # noqa: N806
    try:
        model = YOLOE(str(checkpoint))
    except Exception as exc:  # ultralytics raises many kinds for a file that is not a YOLOE checkpoint
        raise ExportError(f"{checkpoint}: not a YOLOE checkpoint ultralytics can load ({exc})") from exc
    if model.task != "segment":
        raise ExportError(f"{checkpoint}: a {model.task} model; OVAL needs masks, use a -seg checkpoint")
    if hasattr(model.model.model[-1], "lrpc"):
        raise ExportError(f"{checkpoint}: a prompt-free (-pf) checkpoint has a fixed vocabulary; use a -seg one")
    return model


def set_vocabulary(model: Any, names: list[str], embeddings: Path | None = None) -> str:
    """Give the model its classes; returns where the text embeddings came from.

    Without `embeddings`, ultralytics computes them with YOLOE's text encoder (MobileCLIP, which it downloads
    once). With an .npz written by ultralytics' `YOLOE.save_prompt_embeddings`, no network is needed; its names
    must be the vocabulary, in order.
    """
    if embeddings is None:
        model.set_classes(names, model.get_text_pe(names))
        return "text encoder"
    try:
        model.load_prompt_embeddings(embeddings)
    except (OSError, ValueError) as exc:
        raise ExportError(f"{embeddings}: {exc}") from exc
    loaded = list(model.model.names.values()) if isinstance(model.model.names, dict) else list(model.model.names)
    if loaded != names:
        raise ExportError(f"{embeddings}: embeddings are for {len(loaded)} other class names, not the vocabulary")
    return f"file {embeddings.name}"


def export_yoloe(
    model: Any, names: list[str], out: Path, *, name: str, imgsz: int = IMGSZ, source: dict | None = None
) -> Path:
    """Export `model` (classes already set) to `out/<name>.onnx`, recording how in its metadata."""
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"{name}.onnx"
    with tempfile.TemporaryDirectory(prefix="oval-export-") as tmp:
        # ultralytics writes next to the checkpoint (`pt_path`): point it at a scratch folder, so a read-only
        # model folder is fine and nothing is left beside the weights.
        before = getattr(model.model, "pt_path", None)
        model.model.pt_path = str(Path(tmp) / f"{name}.pt")
        try:
            written = model.export(format="onnx", imgsz=imgsz, dynamic=False, half=False, device="cpu", verbose=False)
        finally:
            model.model.pt_path = before
        shutil.move(str(written), target)
    add_metadata(
        target,
        {
            "model": "yoloe",
            "classes": len(names),
            "vocabulary_sha256": vocabulary_sha256(names),
            "imgsz": imgsz,
            "ultralytics": ultralytics().__version__,
            **(source or {}),
        },
    )
    return target


def checkpoint_record(checkpoint: Path, embeddings_source: str) -> dict[str, str]:
    return {"checkpoint": checkpoint.name, "checkpoint_sha256": file_sha256(checkpoint), "text": embeddings_source}


__all__ = ["IMGSZ", "ExportError", "checkpoint_record", "export_yoloe", "load_yoloe", "set_vocabulary"]
