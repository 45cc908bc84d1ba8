"""`oval models export yoloe|sam`: official checkpoints to the ONNX files and models-config fragment OVAL reads."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from oval.cli.apps import command_group
from oval.cli.errors import fail

models_app = command_group("Prepare model files for `--adapters real`.")
export_app = command_group("Export official checkpoints to ONNX (needs pip install -e '.\\[export]').")
models_app.add_typer(export_app, name="export")


def _need_extra(module: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is None:
        fail(f"{module} is not installed: pip install -e '.[export]' (labeling itself never needs it)")


@export_app.command("yoloe")
def export_yoloe_command(
    checkpoint: Annotated[Path, typer.Option(metavar="FILE", help="A YOLOE -seg checkpoint, e.g. yoloe-11l-seg.pt.")],
    out: Annotated[Path, typer.Option(metavar="DIR", help="Folder for the .onnx file and models.yaml.")] = Path(
        "models"
    ),
    vocabulary: Annotated[
        str, typer.Option(metavar="FILE", help="Class names, one per line; 'lvis' = LVIS's 1,203 categories.")
    ] = "lvis",
    embeddings: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Text embeddings saved by ultralytics' YOLOE.save_prompt_embeddings (.npz), in the vocabulary's "
            "order; default: compute them with YOLOE's text encoder (ultralytics downloads it once).",
        ),
    ] = None,
    imgsz: Annotated[int, typer.Option(min=32, max=4096, metavar="PX", help="Square input size of the export.")] = 640,
) -> None:
    """YOLOE with the vocabulary baked in: writes DIR/<checkpoint>.onnx and the detector entry of DIR/models.yaml."""
    _need_extra("ultralytics")
    from oval.export.fragment import update_fragment
    from oval.export.vocabulary import VocabularyError
    from oval.export.vocabulary import vocabulary as read_vocabulary
    from oval.export.yoloe import ExportError, checkpoint_record, export_yoloe, load_yoloe, set_vocabulary

    if imgsz % 32:
        fail(f"--imgsz {imgsz}: must be a multiple of 32 (YOLOE's largest stride)")
    try:
        names = read_vocabulary(vocabulary)
        model = load_yoloe(checkpoint)
        source = set_vocabulary(model, names, embeddings)
        path = export_yoloe(
            model, names, out, name=checkpoint.stem, imgsz=imgsz, source=checkpoint_record(checkpoint, source)
        )
    except (ExportError, VocabularyError) as exc:
        fail(exc)
    fragment = update_fragment(out, "detector", {"path": path.name, "conf": 0.25, "iou": 0.7})
    typer.echo(f"wrote {path} ({len(names)} classes, input [1, 3, {imgsz}, {imgsz}], text embeddings: {source})")
    typer.echo(f"wrote {fragment} (detector); check it with: oval check-models --config {fragment}")


@export_app.command("sam")
def export_sam_command(
    checkpoint: Annotated[
        Path, typer.Option(metavar="FILE", help="A segment-anything checkpoint, e.g. sam_vit_h_4b8939.pth.")
    ],
    model_type: Annotated[str, typer.Option("--model-type", metavar="TYPE", help="vit_b, vit_l or vit_h.")],
    out: Annotated[Path, typer.Option(metavar="DIR", help="Folder for the .onnx files and models.yaml.")] = Path(
        "models"
    ),
) -> None:
    """SAM's image encoder and prompt decoder: writes DIR/<name>_encoder.onnx, DIR/<name>_decoder.onnx and the
    segmentor entry of DIR/models.yaml."""
    _need_extra("segment_anything")
    from oval.export.fragment import update_fragment
    from oval.export.sam import checkpoint_record, export_sam, load_sam
    from oval.export.yoloe import ExportError

    try:
        sam = load_sam(checkpoint, model_type)
        encoder, decoder = export_sam(
            sam, out, name=f"sam_{model_type}", source=checkpoint_record(checkpoint, model_type)
        )
    except ExportError as exc:
        fail(exc)
    fragment = update_fragment(out, "segmentor", {"encoder": encoder.name, "decoder": decoder.name})
    typer.echo(f"wrote {encoder} and {decoder} ({model_type}; decoder: 4 mask tokens, predicted IoU scores)")
    typer.echo(f"wrote {fragment} (segmentor); check it with: oval check-models --config {fragment}")


__all__ = ["models_app"]
