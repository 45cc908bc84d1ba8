"""A manifest: a CSV or Parquet file listing image paths (relative to the manifest's folder).

Columns: `image_path` (required), and optionally `scene`, `split`, `frame_index`, `camera`, `width`,
`height`. A path that is absolute or climbs out of the manifest's folder ('..') is refused, with its row.
"""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Iterator
from typing import Any

import pyarrow.parquet as pq

from oval.datasets.base import DatasetError, frame
from oval.datasets.storage import DataRoot

OPTIONAL = {"scene": str, "split": str, "frame_index": int, "camera": str, "width": int, "height": int}


BATCH = 65_536  # manifest rows turned into Python objects at a time


def _rows(data: DataRoot, name: str) -> Iterator[dict[str, Any]]:
    """The manifest's rows, a batch at a time: a 1.3M-row manifest never becomes 1.3M dicts at once."""
    raw = data.read_bytes(name)
    try:
        if name.endswith(".parquet"):
            for batch in pq.ParquetFile(io.BytesIO(raw)).iter_batches(BATCH):
                yield from batch.to_pylist()
            return
        yield from csv.DictReader(io.StringIO(raw.decode("utf-8-sig")))
    except Exception as exc:  # pyarrow and csv raise many kinds; all mean the same here
        raise DatasetError(f"{data.uri}/{name}: unreadable manifest ({exc})") from exc


class ManifestReader:
    name = "manifest"
    layout = "a CSV or Parquet file with an image_path column (paths relative to its folder)"
    root_env = "OVAL_MANIFEST"

    def image_root(self, root: str) -> str:
        return root.rstrip("/").rpartition("/")[0] or "."

    def frames(self, root: str) -> Iterator[dict]:
        folder, _, name = root.rstrip("/").rpartition("/")
        data = DataRoot.open(folder or ".")
        if not name.endswith((".csv", ".parquet")) or not data.is_file(name):
            raise DatasetError(
                f"dataset 'manifest': {root} is not a .csv or .parquet file; pass --root FILE or set {self.root_env}"
            )
        rows = _rows(data, name)
        first = next(rows, None)
        if first is None or "image_path" not in first:
            raise DatasetError(f"{root}: a manifest needs an image_path column and at least one row")
        problems = []
        for line, row in enumerate(itertools.chain([first], rows), start=2 if name.endswith(".csv") else 1):
            rel = str(row.get("image_path") or "")
            forward = rel.replace("\\", "/")
            if forward != rel and not forward.startswith("/") and ":" not in rel and ".." not in forward.split("/"):
                # Shown as written: repr would double every backslash.
                problems.append(
                    f"row {line}: image_path '{rel}' is written with backslashes (a Windows path); write it with "
                    f"forward slashes, as '{forward}'"
                )
                continue
            if not rel or rel.startswith("/") or "\\" in rel or ".." in rel.split("/") or "://" in rel:
                shown = f"'{rel}'" if "\\" in rel else repr(rel)  # a Windows path as written, not doubled
                problems.append(f"row {line}: image_path {shown} must be a relative path inside {folder or '.'}")
                continue
            fields: dict[str, Any] = {}
            for key, kind in OPTIONAL.items():
                value = row.get(key)
                if value not in (None, ""):
                    try:
                        fields[key] = kind(value)
                    except ValueError:
                        problems.append(f"row {line}: {key} {value!r} is not {kind.__name__}")
            yield frame("manifest", rel, **fields)
        if problems:
            raise DatasetError(f"{root}: {len(problems)} bad row(s): " + "; ".join(problems[:10]))
