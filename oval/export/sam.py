"""SAM: a segment-anything checkpoint to the two ONNX graphs `SamSegmentor` runs.

- The image encoder (`sam.image_encoder`) with `torch.onnx.export`: input `images` [1, 3, 1024, 1024], already
  resized, normalised and padded by OVAL exactly as `SamPredictor` does; output `image_embeddings` [1, 256, 64, 64].
- The prompt decoder with segment-anything's own `SamOnnxModel`, as its `scripts/export_onnx_model.py` does:
  `return_single_mask=False` (all four mask tokens come out and OVAL chooses, as `SamPredictor` does for one
  point), `use_stability_score=False` (`iou_predictions` stays the predicted IoU; OVAL computes stability on the
  upscaled logits itself), dynamic `num_points`, opset 17.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from oval.export.digest import file_sha256
from oval.export.onnx_meta import add_metadata
from oval.export.yoloe import ExportError

MODEL_TYPES = ("vit_b", "vit_l", "vit_h")
OPSET = 17


def load_sam(checkpoint: Path, model_type: str) -> Any:
    """segment-anything's model of `model_type` with the checkpoint's weights (sam_vit_b_01ec64.pth, ...)."""
    if model_type not in MODEL_TYPES:
        raise ExportError(f"unknown SAM model type {model_type!r}; choose one of {', '.join(MODEL_TYPES)}")
    if not checkpoint.is_file():
        raise ExportError(f"{checkpoint}: no such checkpoint")
    from segment_anything import sam_model_registry

    try:
        return sam_model_registry[model_type](checkpoint=str(checkpoint))
    except RuntimeError as exc:  # load_state_dict: missing/unexpected keys or size mismatches
        first = str(exc).splitlines()[0]
        raise ExportError(f"{checkpoint}: not a {model_type} checkpoint ({first})") from exc
    except Exception as exc:  # a file torch cannot unpickle
        raise ExportError(f"{checkpoint}: cannot load as a SAM checkpoint ({exc})") from exc


def export_sam(sam: Any, out: Path, *, name: str, source: dict | None = None) -> tuple[Path, Path]:
    """Write `out/<name>_encoder.onnx` and `out/<name>_decoder.onnx`; returns both paths."""
    import torch
    from segment_anything.utils.onnx import SamOnnxModel

    out.mkdir(parents=True, exist_ok=True)
    encoder_path, decoder_path = out / f"{name}_encoder.onnx", out / f"{name}_decoder.onnx"
    sam = sam.eval()
    size = sam.image_encoder.img_size
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about Python ints: the official script hides them too
        torch.onnx.export(
            sam.image_encoder,
            (torch.zeros(1, 3, size, size),),
            str(encoder_path),
            input_names=["images"],
            output_names=["image_embeddings"],
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
        decoder = SamOnnxModel(sam, return_single_mask=False, use_stability_score=False, return_extra_metrics=False)
        embed_dim = sam.prompt_encoder.embed_dim
        embed_size = sam.prompt_encoder.image_embedding_size
        mask_size = [4 * x for x in embed_size]
        dummy = {
            "image_embeddings": torch.randn(1, embed_dim, *embed_size, dtype=torch.float),
            "point_coords": torch.randint(low=0, high=1024, size=(1, 5, 2), dtype=torch.float),
            "point_labels": torch.randint(low=0, high=4, size=(1, 5), dtype=torch.float),
            "mask_input": torch.randn(1, 1, *mask_size, dtype=torch.float),
            "has_mask_input": torch.tensor([1], dtype=torch.float),
            "orig_im_size": torch.tensor([1500, 2250], dtype=torch.float),
        }
        decoder(**dummy)
        torch.onnx.export(
            decoder,
            tuple(dummy.values()),
            str(decoder_path),
            input_names=list(dummy),
            output_names=["masks", "iou_predictions", "low_res_masks"],
            dynamic_axes={"point_coords": {1: "num_points"}, "point_labels": {1: "num_points"}},
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
    record = {
        "model": "sam",
        "opset": OPSET,
        "return_single_mask": False,
        "use_stability_score": False,
        **(source or {}),
    }
    add_metadata(encoder_path, {**record, "part": "encoder"})
    add_metadata(decoder_path, {**record, "part": "decoder"})
    return encoder_path, decoder_path


def checkpoint_record(checkpoint: Path, model_type: str) -> dict[str, str]:
    return {"checkpoint": checkpoint.name, "checkpoint_sha256": file_sha256(checkpoint), "model_type": model_type}


__all__ = ["MODEL_TYPES", "checkpoint_record", "export_sam", "load_sam"]
