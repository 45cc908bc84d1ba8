"""Dataset readers by name, and where each looks for its data."""

from __future__ import annotations

import os

from oval.datasets.base import DatasetError, DatasetReader
from oval.datasets.demo import DemoReader
from oval.datasets.folder import FolderReader

READERS: dict[str, type] = {"demo": DemoReader, "folder": FolderReader}
DEFAULT_ROOTS = {"demo": "data/demo"}


def get_reader(name: str) -> DatasetReader:
    if name not in READERS:
        raise DatasetError(f"unknown dataset {name!r}: available readers are {', '.join(sorted(READERS))}")
    return READERS[name]()


def resolve_root(name: str, root: str | None) -> str:
    """--root, else the reader's environment variable, else its default; a clear error says what to set."""
    reader = get_reader(name)
    chosen = root or os.environ.get(reader.root_env) or DEFAULT_ROOTS.get(name)
    if not chosen:
        raise DatasetError(f"dataset {name!r}: no data root; pass --root DIR or set {reader.root_env}")
    return chosen


__all__ = ["DEFAULT_ROOTS", "READERS", "DatasetError", "get_reader", "resolve_root"]
