"""Importing ultralytics for export: never pip-install at run time, never phone home, leave PIL alone."""

from __future__ import annotations

import os
from typing import Any


def ultralytics() -> Any:
    # ultralytics installs missing helpers (onnxslim, pi-heif, ...) and checks for updates unless told not to;
    # an export must use exactly what the `export` extra installed, and works offline.
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_OFFLINE", "true")
    from PIL import Image

    pil_open = Image.open
    import ultralytics as module

    # Importing ultralytics replaces PIL.Image.open process-wide with a wrapper that, on a file PIL cannot
    # identify, tries to install and register a HEIF plugin. OVAL's image decoding (oval/imaging.py) relies on
    # PIL's own errors, and export reads no images through PIL, so the original goes back.
    Image.open = pil_open
    return module
