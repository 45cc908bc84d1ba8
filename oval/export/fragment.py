"""The models-config fragment an export leaves next to its ONNX files (`models.yaml`, paths relative to it).

Exporting YOLOE and SAM into one folder fills one fragment with both entries; the endpoints (captioner,
condenser, judge) are added by hand. `oval check-models --config DIR/models.yaml` checks the result.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

FRAGMENT = "models.yaml"
HEADER = (
    "# Written by `oval models export`; paths are relative to this file.\n"
    "# Add captioner, condenser and judge endpoints (see configs/models.example.yaml), then run\n"
    "#   oval check-models --config {path}\n"
)


def update_fragment(out: Path, role: str, entry: dict[str, Any]) -> Path:
    """Set `role` in `out/models.yaml` (created if missing), keeping every other entry already there."""
    from oval.config import load_config_file

    path = out / FRAGMENT
    data: dict[str, Any] = load_config_file(str(path)) if path.exists() else {}
    data[role] = entry
    path.write_text(HEADER.format(path=path) + yaml.safe_dump(data, sort_keys=False))
    return path


__all__ = ["FRAGMENT", "update_fragment"]
