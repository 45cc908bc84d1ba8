"""Where a mixture's image paths point: relative to one image root, so a mixture moves with its images.

A mixture's rows and conversations name each image by its path relative to `image_root`, written in the
manifest. By default the image root is the deepest folder that holds every run's dataset root (the root
itself for one run); `--image-root` sets it (every dataset root must lie under it), and `--absolute-paths`
keeps full paths (or URIs) instead. Local roots, and URIs of one scheme and bucket, have a common folder;
a mix of both has none, and is refused with what to pass instead.
"""

from __future__ import annotations

import os
import posixpath


class NoCommonRoot(ValueError):
    """The runs' dataset roots share no folder to make image paths relative to."""


def _split(root: str) -> tuple[str, list[str]]:
    """('s3://bucket', ['a', 'b']) for 's3://bucket/a/b'; ('', ['home', 'x']) for '/home/x'."""
    if "://" in root:
        scheme, rest = root.split("://", 1)
        bucket, *parts = rest.strip("/").split("/")
        return f"{scheme}://{bucket}", [p for p in parts if p]
    return "", [p for p in os.path.abspath(root).split(os.sep) if p]


def _join(anchor: str, parts: list[str]) -> str:
    return f"{anchor}/{'/'.join(parts)}".rstrip("/") if anchor else "/" + "/".join(parts)


def common_root(roots: list[str]) -> str:
    """The deepest folder (or URI prefix) that holds every root."""
    split = [_split(r) for r in roots]
    anchors = {a for a, _ in split}
    if len(anchors) != 1:
        raise NoCommonRoot(
            f"the runs' dataset roots ({', '.join(sorted(set(roots)))}) share no folder: pass --image-root DIR "
            "or --absolute-paths"
        )
    parts = split[0][1]
    for _, other in split[1:]:
        n = 0
        while n < min(len(parts), len(other)) and parts[n] == other[n]:
            n += 1
        parts = parts[:n]
    return _join(anchors.pop(), parts)


def prefix_under(root: str, image_root: str) -> str:
    """`root` as a path relative to `image_root` ('' when equal); ValueError when it is not under it."""
    anchor, parts = _split(root)
    base_anchor, base = _split(image_root)
    if anchor != base_anchor or parts[: len(base)] != base:
        raise ValueError(f"dataset root {root} is not under --image-root {image_root}")
    return "/".join(parts[len(base) :])


def relative_image(prefix: str, rel: str) -> str:
    return posixpath.join(prefix, rel) if prefix else rel


def resolve_image(image_root: str, rel: str) -> str:
    """The full path (or URI) of an image path relative to `image_root`."""
    return f"{image_root.rstrip('/')}/{rel}" if "://" in image_root else os.path.join(image_root, rel)


__all__ = ["NoCommonRoot", "common_root", "prefix_under", "relative_image", "resolve_image"]
