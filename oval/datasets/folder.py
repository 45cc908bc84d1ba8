"""A plain folder of images (searched recursively) or a glob; the first sub-folder level is the scene."""

from __future__ import annotations

import fnmatch
from collections.abc import Iterator

from oval.datasets.base import DatasetError, frame, is_image, require_root, undecoded_note
from oval.datasets.storage import DataRoot

GLOB_CHARS = "*?["


def split_glob(root: str) -> tuple[str, str | None]:
    """'/data/imgs/**/*.jpg' -> ('/data/imgs', '**/*.jpg'); a plain folder has no pattern."""
    parts = root.split("/")
    for i, part in enumerate(parts):
        if any(c in part for c in GLOB_CHARS):
            return "/".join(parts[:i]) or "/", "/".join(parts[i:])
    return root, None


def matches(rel: str, pattern: str) -> bool:
    # '**/' matches any number of folders, including none.
    return fnmatch.fnmatchcase(rel, pattern) or (pattern.startswith("**/") and fnmatch.fnmatchcase(rel, pattern[3:]))


class FolderReader:
    name = "folder"
    layout = (
        "ROOT/**/*.{jpg,jpeg,png,bmp,tif,webp}, or a glob such as 'ROOT/**/*.jpg'; scene = first folder below ROOT"
    )
    root_env = "OVAL_FOLDER_ROOT"

    def __init__(self, dataset: str = "folder") -> None:
        self.dataset = dataset
        self.notes: list[str] = []  # what the listing left out, for the user (filled by `frames`)

    def image_root(self, root: str) -> str:
        return split_glob(root)[0]

    def frames(self, root: str) -> Iterator[dict]:
        base, pattern = split_glob(root)
        require_root(self.dataset, base, self.root_env)
        data = DataRoot.open(base)
        listed = [r for r in data.list_files() if pattern is None or matches(r, pattern)]
        paths = [r for r in listed if is_image(r)]
        note = undecoded_note(listed, base)
        if not paths:
            raise DatasetError(f"dataset {self.dataset!r}: no images under {root}" + (f" ({note})" if note else ""))
        self.notes = [note] if note else []
        for rel in paths:
            parts = rel.split("/")
            yield frame(self.dataset, rel, scene=parts[0] if len(parts) > 1 else None)
