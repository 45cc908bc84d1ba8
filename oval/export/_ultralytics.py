"""Importing ultralytics for export: never pip-install at run time, never phone home."""

from __future__ import annotations

import os
from typing import Any


def ultralytics() -> Any:
    # ultralytics installs missing helpers (onnxslim, ...) and checks for updates unless told not to; an export
    # must use exactly what the `export` extra installed, and works offline.
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_OFFLINE", "true")
    import ultralytics as module

    return module
