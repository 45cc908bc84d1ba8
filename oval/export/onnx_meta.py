"""OVAL's record of how an ONNX file was exported, kept in the file's own metadata (`oval_export`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

META_KEY = "oval_export"


def add_metadata(path: Path, record: dict[str, Any]) -> None:
    """Write `record` as JSON under `oval_export`, keeping the metadata the exporter wrote."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    kept = [p for p in model.metadata_props if p.key != META_KEY]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    model.metadata_props.append(onnx.StringStringEntryProto(key=META_KEY, value=json.dumps(record, sort_keys=True)))
    onnx.save(model, str(path))


def read_metadata(custom: dict[str, str]) -> dict[str, Any] | None:
    """The `oval_export` record from an ONNX Runtime session's custom metadata map, if OVAL exported it."""
    raw = custom.get(META_KEY)
    if raw is None:
        return None
    try:
        record = json.loads(raw)
    except json.JSONDecodeError:
        return None
    return record if isinstance(record, dict) else None


__all__ = ["META_KEY", "add_metadata", "read_metadata"]
