"""Importing ultralytics for export: never pip-install at run time, never phone home, leave the process alone."""

from __future__ import annotations

import os
from typing import Any


def ultralytics() -> Any:
    # ultralytics installs missing helpers (onnxslim, pi-heif, ...) and checks for updates unless told not to;
    # an export must use exactly what the `export` extra installed, and works offline.
    os.environ.setdefault("YOLO_AUTOINSTALL", "false")
    os.environ.setdefault("YOLO_OFFLINE", "true")
    import cv2
    import numpy as np
    from PIL import Image

    pil_open, printoptions, cv2_threads = Image.open, np.get_printoptions(), cv2.getNumThreads()
    import ultralytics as module

    # Importing ultralytics changes process-wide state: PIL.Image.open becomes a wrapper that, on a file PIL
    # cannot identify, tries to install a HEIF plugin (OVAL's decoding in oval/imaging.py relies on PIL's own
    # errors), OpenCV drops to one thread, and numpy's print options change. The export needs none of it.
    Image.open = pil_open
    np.set_printoptions(**printoptions)
    cv2.setNumThreads(cv2_threads)
    return module
