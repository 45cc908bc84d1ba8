"""Whole images sampled from a run's annotations, read in SQL so that only the sample reaches Python.

The review page and a golden export show a few dozen images, but a run at the paper's scale holds 10.7 M
sparse objects on 1.3 M images: fetched as Python rows, they take tens of GB. Here DuckDB counts the objects
per image (one row per image, as Arrow), the sample is ranked on those ids, and only the sampled images' rows
are fetched.
"""

from __future__ import annotations

import hashlib
import heapq
from collections.abc import Iterable, Iterator
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from oval.ids import stable_hash


def objects_per_image(con: duckdb.DuckDBPyConnection, files: list[str]) -> pa.Table:
    """One row per image with objects in `files`: image_id, objects (its object count)."""
    return con.sql(
        "SELECT image_id, count(*) AS objects FROM read_parquet(?, union_by_name = true) GROUP BY image_id",
        params=[files],
    ).to_arrow_table()


def values_of(chunks: Iterable[pa.Array]) -> Iterator[Any]:
    """Values one at a time, converted a chunk at a time (a column's chunks, or one column of each record batch
    DuckDB streams): as one list, 1.3 M image ids take 110 MiB."""
    for chunk in chunks:
        yield from chunk.to_pylist()


def ranked(image_ids: Iterable[str], salt: str, seed: int, k: int) -> list[str]:
    """The `k` images first in the seeded order `stable_hash(salt, seed, image_id)`, in that order."""
    # The digest that stable_hash hex-encodes, with the joined prefix encoded once: the same order (hex keeps
    # the order of equal-length bytes), in less than half the time over 1.3 M images.
    prefix = "\x1f".join((salt, str(seed), "")).encode()
    size = len(stable_hash("")) // 2
    return heapq.nsmallest(k, image_ids, key=lambda i: hashlib.blake2b(prefix + i.encode(), digest_size=size).digest())


def images_per_count(per_image: pa.Table, without_objects: int = 0) -> list[int]:
    """Images by object count: entry n is the number of images with n objects."""
    counts = per_image.column("objects").to_numpy()
    bins = np.bincount(counts, minlength=1) if len(counts) else np.zeros(1, dtype=np.int64)
    bins[0] += without_objects
    return [int(b) for b in bins]


def rows_of(
    con: duckdb.DuckDBPyConnection,
    files: list[str],
    columns: list[str],
    image_ids: list[str],
    order: str | None = None,
) -> list[dict[str, Any]]:
    """The rows of `files` on `image_ids`, as dicts of `columns`, sorted by `order`, or else in the order the
    files hold them (a filtered scan is not bound to keep it by itself)."""
    if not image_ids:
        return []
    by = order or "list_position(?, filename), file_row_number"
    # A list of values, not a join: DuckDB pushes it into the Parquet scan, which then reads the other
    # columns only where an id matched (0.55 against 0.76 s over 10.7 M rows for 24 images).
    cursor = con.execute(
        f"SELECT {', '.join(columns)} FROM read_parquet(?, union_by_name = true, filename = true, "
        f"file_row_number = true) WHERE image_id IN ({', '.join('?' * len(image_ids))}) ORDER BY {by}",
        [files, *image_ids] + ([] if order else [files]),
    )
    names = [d[0] for d in cursor.description]
    return [dict(zip(names, values, strict=True)) for values in cursor.fetchall()]


def has_column(con: duckdb.DuckDBPyConnection, files: list[str], column: str) -> bool:
    """Whether any of the Parquet `files` has `column` (frames written before OVAL read containers have no
    byte_offset)."""
    described = con.execute("DESCRIBE SELECT * FROM read_parquet(?, union_by_name = true)", [files]).fetchall()
    return column in {c[0] for c in described}


def frame_locations(
    con: duckdb.DuckDBPyConnection, frame_files: list[str], image_ids: list[str]
) -> dict[str, tuple[int, int]]:
    """image_id -> (byte offset, byte length) of each of `image_ids` whose frame is inside a container file
    (ScanNet's raw .sens: its image_path names the container, which is no image). The annotations do not
    carry these; the frames table does."""
    if not image_ids or not has_column(con, frame_files, "byte_offset"):
        return {}
    rows = con.execute(
        "SELECT image_id, byte_offset, byte_length FROM read_parquet(?, union_by_name = true) "
        f"WHERE byte_offset IS NOT NULL AND image_id IN ({', '.join('?' * len(image_ids))})",
        [frame_files, *image_ids],
    ).fetchall()
    return {image_id: (int(offset), int(length)) for image_id, offset, length in rows}


__all__ = [
    "frame_locations", "has_column", "images_per_count", "objects_per_image", "ranked", "rows_of", "values_of",
]  # fmt: skip
