"""What a dataset reader is: something that lists a dataset's frames, cheaply and in a stable order."""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import ClassVar, Protocol

from oval.ids import image_id

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


class DatasetError(Exception):
    """A dataset that cannot be listed at all (missing root, empty, unreadable index)."""


class DatasetReader(Protocol):
    name: ClassVar[str]
    layout: ClassVar[str]
    root_env: ClassVar[str]

    def frames(self, root: str) -> Iterator[dict]: ...


def frame_row(
    dataset: str,
    root: str,
    path: str,
    scene: str | None = None,
    frame_index: int | None = None,
    split: str | None = None,
) -> dict:
    rel = os.path.relpath(path, root).replace(os.sep, "/")
    return {
        "dataset": dataset,
        "image_id": image_id(dataset, rel),
        "image_path": rel,
        "split": split,
        "scene": scene,
        "frame_index": frame_index,
    }


def walk_images(root: str) -> list[str]:
    """Every image file under root, sorted, so the frame order never depends on the filesystem."""
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        found.extend(os.path.join(dirpath, f) for f in filenames if f.lower().endswith(IMAGE_SUFFIXES))
    return sorted(found)


def require_root(dataset: str, root: str, env: str) -> None:
    if not os.path.isdir(root):
        raise DatasetError(f"dataset {dataset!r}: root {root} does not exist; pass --root or set {env}")
