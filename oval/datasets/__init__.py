"""Dataset readers by name, and where each looks for its data."""

from __future__ import annotations

import os

from oval.datasets.base import DatasetError, DatasetReader
from oval.datasets.coco import CocoReader
from oval.datasets.demo import DemoReader
from oval.datasets.folder import FolderReader
from oval.datasets.manifest import ManifestReader
from oval.datasets.nuscenes import NuImagesReader, NuScenesReader
from oval.datasets.rendered import GRANDTOUR, HM3D, MATTERPORT3D, NAVILA, ODIN, SUNRGBD
from oval.datasets.scannet import ScanNetReader
from oval.home import default_path

READERS: dict[str, type] = {
    r.name: r
    for r in (
        DemoReader,
        FolderReader,
        ManifestReader,
        ScanNetReader,
        CocoReader,
        NuScenesReader,
        NuImagesReader,
        HM3D,
        MATTERPORT3D,
        NAVILA,
        SUNRGBD,
        ODIN,
        GRANDTOUR,
    )
}
DEFAULT_ROOTS = {"demo": "data/demo"}  # under OVAL_HOME when it is set (oval/home.py)


def get_reader(name: str) -> DatasetReader:
    if name not in READERS:
        raise DatasetError(f"unknown dataset {name!r}: available readers are {', '.join(sorted(READERS))}")
    return READERS[name]()


def image_root(name: str, root: str) -> str:
    """Where a dataset's `image_path`s are relative to (a manifest's folder, a glob's base, else the root)."""
    reader = get_reader(name)
    return reader.image_root(root) if hasattr(reader, "image_root") else root


def resolve_root(name: str, root: str | None) -> str:
    """--root, else the reader's environment variable, else its default; a clear error says what to set."""
    reader = get_reader(name)
    default = DEFAULT_ROOTS.get(name)
    chosen = root or os.environ.get(reader.root_env) or (default_path(default) if default else None)
    if not chosen:
        raise DatasetError(f"dataset {name!r}: no data root; pass --root DIR or set {reader.root_env}")
    return chosen


__all__ = ["DEFAULT_ROOTS", "READERS", "DatasetError", "get_reader", "image_root", "resolve_root"]
