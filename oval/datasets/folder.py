"""A plain folder of images (searched recursively); the first sub-folder level is taken as the scene."""

from __future__ import annotations

from collections.abc import Iterator

from oval.datasets.base import DatasetError, frame_row, require_root, walk_images


class FolderReader:
    name = "folder"
    layout = "ROOT/**/*.{jpg,jpeg,png,bmp,tif,webp}; scene = first folder below ROOT"
    root_env = "OVAL_FOLDER_ROOT"

    def __init__(self, dataset: str = "folder") -> None:
        self.dataset = dataset

    def frames(self, root: str) -> Iterator[dict]:
        require_root(self.dataset, root, self.root_env)
        paths = walk_images(root)
        if not paths:
            raise DatasetError(f"dataset {self.dataset!r}: no images under {root}")
        for path in paths:
            row = frame_row(self.dataset, root, path)
            parts = row["image_path"].split("/")
            row["scene"] = parts[0] if len(parts) > 1 else None
            yield row
