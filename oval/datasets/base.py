"""What a dataset reader is: something that lists a dataset's frames, cheaply and in a stable order."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterator
from typing import Any, ClassVar, Protocol

from oval.ids import image_id

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
# Image formats a folder may hold that OVAL does not decode (phones' HEIC, cameras' raw files, ...): a reader
# that skips them says so, because a run that left them out would look complete.
UNDECODED_SUFFIXES = (
    ".heic", ".heif", ".avif", ".gif", ".jxl", ".jp2", ".j2k", ".psd", ".exr", ".hdr",
    ".dng", ".cr2", ".cr3", ".nef", ".arw", ".orf", ".rw2", ".raf",
)  # fmt: skip
FRAME_FIELDS = (
    "split",
    "scene",
    "frame_index",
    "camera",
    "width",
    "height",
    "pose",
    "intrinsics",
    "byte_offset",
    "byte_length",
)


class DatasetError(Exception):
    """A dataset that cannot be listed at all (missing root, empty, unreadable index)."""


class DatasetReader(Protocol):
    name: ClassVar[str]
    layout: ClassVar[str]
    root_env: ClassVar[str]

    def frames(self, root: str) -> Iterator[dict]: ...


def frame(dataset: str, rel: str, key: str | None = None, **fields: Any) -> dict[str, Any]:
    """A frames row. `key` names the image when `rel` is a container holding many (e.g. 'x.sens#40')."""
    unknown = set(fields) - set(FRAME_FIELDS)
    if unknown:
        raise TypeError(f"unknown frame fields {sorted(unknown)}")
    return {
        "dataset": dataset,
        "image_id": image_id(dataset, key or rel),
        "image_path": rel,
        **{k: fields.get(k) for k in FRAME_FIELDS},
    }


def frame_row(
    dataset: str,
    root: str,
    path: str,
    scene: str | None = None,
    frame_index: int | None = None,
    split: str | None = None,
) -> dict:
    rel = os.path.relpath(path, root).replace(os.sep, "/")
    return frame(dataset, rel, scene=scene, frame_index=frame_index, split=split)


def walk_images(root: str) -> list[str]:
    """Every image file under root, sorted, so the frame order never depends on the filesystem."""
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        found.extend(os.path.join(dirpath, f) for f in filenames if f.lower().endswith(IMAGE_SUFFIXES))
    return sorted(found)


def is_image(rel: str) -> bool:
    return rel.lower().endswith(IMAGE_SUFFIXES)


def undecoded_note(paths: list[str], shown: str) -> str | None:
    """A line saying how many of `paths` (relative to the folder `shown`) are images in formats OVAL does not
    decode, by suffix, with one of them named; None when there are none."""
    skipped = [p for p in paths if p.lower().endswith(UNDECODED_SUFFIXES)]
    if not skipped:
        return None
    by_suffix = Counter(os.path.splitext(p)[1].lower() for p in skipped)
    kinds = ", ".join(f"{suffix} {n}" for suffix, n in sorted(by_suffix.items(), key=lambda kv: (-kv[1], kv[0])))
    return (
        f"skipped {len(skipped)} image(s) in formats OVAL does not decode ({kinds}), e.g. "
        f"{shown.rstrip('/')}/{min(skipped)}; convert them to JPEG or PNG to label them"
    )


def require_root(dataset: str, root: str, env: str) -> None:
    from oval.datasets.storage import DataRoot

    if not DataRoot.open(root).is_dir():
        raise DatasetError(f"dataset {dataset!r}: root {root} does not exist; pass --root or set {env}")


def trailing_int(name: str) -> int | None:
    """The number a frame file name ends with ('frame-000042.color.jpg' -> 42), if any."""
    stem = name.rsplit("/", 1)[-1].split(".")[0]
    digits = ""
    for ch in reversed(stem):
        if not ch.isdigit():
            break
        digits = ch + digits
    return int(digits) if digits else None
