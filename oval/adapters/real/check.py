"""`oval check-models`: validate each ONNX file's signature and ping each endpoint with a tiny request."""

from __future__ import annotations

from typing import Any

import numpy as np

from oval.config import ModelsConfig, RetryConfig

SAM_DECODER_INPUTS = {
    "image_embeddings",
    "point_coords",
    "point_labels",
    "mask_input",
    "has_mask_input",
    "orig_im_size",
}


def _onnx(path: str, providers: list[str], role: str) -> tuple[Any, str]:
    from oval.adapters.real.vision import model_file, open_session

    if "://" not in path:  # ONNX Runtime's own error repeats the path in a stack and says nothing of the fix
        model_file(path, role)
    session = open_session(path, providers)
    return session, ", ".join(session.get_providers())


def check_detector(cfg: Any) -> str:
    session, providers = _onnx(cfg.path, cfg.providers, "detector")
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if len(inputs) != 1 or len(inputs[0].shape) != 4 or inputs[0].shape[1] != 3:
        raise ValueError(f"expected one input [1,3,S,S], got {[(i.name, i.shape) for i in inputs]}")
    if len(outputs) != 2 or len(outputs[0].shape) != 3 or len(outputs[1].shape) != 4:
        raise ValueError(
            f"expected outputs [1,C,N] and [1,32,h,w] (a -seg export), got {[(o.name, o.shape) for o in outputs]}"
        )
    names = session.get_modelmeta().custom_metadata_map.get("names")
    if not names:
        raise ValueError("no class names in the ONNX metadata: export with ultralytics after set_classes()")
    return f"ok: input {inputs[0].shape}, outputs {outputs[0].shape} {outputs[1].shape}; providers {providers}"


def check_segmentor(cfg: Any) -> str:
    encoder, providers = _onnx(cfg.encoder, cfg.providers, "segmentor")
    shape = encoder.get_inputs()[0].shape
    if list(shape)[1:] != [3, 1024, 1024]:
        raise ValueError(f"{cfg.encoder}: encoder input {shape}, expected [1,3,1024,1024]")
    decoder, _ = _onnx(cfg.decoder, cfg.providers, "segmentor")
    names = {i.name for i in decoder.get_inputs()}
    if names != SAM_DECODER_INPUTS:
        raise ValueError(f"{cfg.decoder}: decoder inputs {sorted(names)}, expected {sorted(SAM_DECODER_INPUTS)}")
    outs = {o.name for o in decoder.get_outputs()}
    if not {"masks", "iou_predictions"} <= outs:
        raise ValueError(f"{cfg.decoder}: decoder outputs {sorted(outs)} lack masks / iou_predictions")
    return f"ok: encoder {shape}, decoder inputs as exported by segment-anything; providers {providers}"


def check_endpoint(role: str, cfg: Any) -> str:
    from oval.adapters.base import ModelError
    from oval.adapters.real.chat import ChatClient, png_data_url, user_message

    client = ChatClient(cfg, RetryConfig(max_attempts=1))
    image = None
    if role == "captioner":  # DAM accepts only RGBA images
        rgba = np.zeros((8, 8, 4), np.uint8)
        rgba[2:6, 2:6] = 255
        image = png_data_url(rgba)
    (answer,) = client.run_all([{"messages": user_message("Reply with OK.", image), "max_tokens": 8}])
    if isinstance(answer, ModelError):
        raise ValueError(f"{cfg.base_url} ({cfg.model}): {answer.kind}: {answer.message}")
    return f"ok: {cfg.base_url} answers as {cfg.model}"


def check_models(models: ModelsConfig) -> list[tuple[str, bool, str]]:
    """(role, ok, message) for every configured model."""
    results = []
    for role in ("detector", "segmentor", "captioner", "condenser", "judge", "pools"):
        cfg = getattr(models, role)
        if cfg is None:
            continue
        try:
            if role == "detector":
                message = check_detector(cfg)
            elif role == "segmentor":
                message = check_segmentor(cfg)
            else:
                message = check_endpoint(role, cfg)
            results.append((role, True, message))
        except Exception as exc:  # every failure becomes a line of the report, naming the file or endpoint
            results.append((role, False, f"{type(exc).__name__}: {exc}"))
    return results


__all__ = ["check_models"]
