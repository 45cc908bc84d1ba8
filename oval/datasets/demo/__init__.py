"""The embedded demo dataset: generated on first use, no download."""

from __future__ import annotations

import os
from collections.abc import Iterator

from oval.datasets.base import frame_row, walk_images
from oval.datasets.demo.generate import DEFAULT_IMAGES, FRAMES_PER_SCENE, ensure_demo_dataset


class DemoReader:
    name = "demo"
    layout = "ROOT/images/sceneNNN/NNNNN.png + ROOT/ground_truth.parquet (generated on first use)"
    root_env = "OVAL_DEMO_ROOT"

    def frames(self, root: str) -> Iterator[dict]:
        ensure_demo_dataset(root)
        for path in walk_images(os.path.join(root, "images")):
            row = frame_row("demo", root, path)
            _, scene, name = row["image_path"].split("/")
            row["scene"], row["frame_index"] = scene, int(name.split(".")[0])
            yield row


__all__ = ["DEFAULT_IMAGES", "FRAMES_PER_SCENE", "DemoReader", "ensure_demo_dataset"]
