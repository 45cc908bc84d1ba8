"""What a careful human would say about a pseudo-label on a demo image, read off its ground truth.

A label is correct at its anchor when the anchor pixel lies on a ground-truth instance (clutter and
specks are no instance) and the label names that instance's colour and category (or a synonym of it),
e.g. 'red chair' or 'red seat' on a red chair. This stands in for the human judges of the paper's golden set.
"""

from __future__ import annotations

import os
from collections import defaultdict
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from oval.catalog import ALL_CATEGORIES
from oval.masks import decode_rle


def label_is_right(label: str, category: str, colour: str) -> bool:
    cat = ALL_CATEGORIES.get(category)
    names = {category, *(cat.synonyms if cat else ())}
    return label.strip().lower() in {f"{colour} {name}" for name in names}


class DemoTruth:
    """Ground truth of a demo dataset, indexed by image path; instance masks decoded once per image."""

    def __init__(self, demo_root: str) -> None:
        path = os.path.join(demo_root, "ground_truth.parquet")
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path}: not found; is {demo_root} a demo dataset root?")
        self.rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for row in pq.read_table(path).to_pylist():
            self.rows[row["image_path"]].append(row)
        self._ids: dict[str, np.ndarray] = {}

    def instance_at(self, image_path: str, x: int, y: int, width: int, height: int) -> dict[str, Any] | None:
        if image_path not in self._ids:
            ids = np.full((height, width), -1, np.int32)
            for k, row in enumerate(self.rows.get(image_path, [])):
                ids[decode_rle(row["mask_rle"], height, width)] = k
            self._ids[image_path] = ids
        k = int(self._ids[image_path][y, x])
        return None if k < 0 else self.rows[image_path][k]

    def is_correct(self, image_path: str, label: str, px: tuple[int, int], size: tuple[int, int]) -> bool:
        inst = self.instance_at(image_path, px[0], px[1], size[0], size[1])
        return inst is not None and label_is_right(label, inst["category"], inst["colour"])


__all__ = ["DemoTruth", "label_is_right"]
