"""Listing a run's frames: the reader's frames minus excluded scenes, subsampled, limited, as Arrow."""

from __future__ import annotations

import itertools
from typing import Any

import pyarrow as pa

from oval.config import RunConfig
from oval.datasets import DatasetError, get_reader
from oval.datasets.exclusions import exclusion_patterns, is_excluded
from oval.datasets.subsample import subsample
from oval.schemas import FrameRow, to_table

FRAME_BATCH = 65_536  # frames converted to Arrow at a time while listing


def frame_table(run: RunConfig) -> pa.Table:
    """The frames to label, as one Arrow table: the reader's listing minus excluded scenes, subsampled,
    then limited.

    The listing streams through the filters into Arrow batches, so the driver holds the frames in columnar
    form (a few hundred bytes each, against 1-2 KB as Python dicts): about 0.5 GB for 1.3 M ScanNet frames
    with poses and intrinsics."""
    patterns = [
        p for ps in exclusion_patterns(run.dataset, run.root, run.exclude, run.exclude_defaults).values() for p in ps
    ]
    frames = iter(get_reader(run.dataset).frames(run.root))
    if patterns:
        frames = (f for f in frames if not is_excluded(f.get("scene"), patterns))
    frames = subsample(frames, run.frame_step, run.min_travel)
    if run.limit is not None:
        frames = itertools.islice(frames, run.limit)
    batches, chunk = [], []
    for f in frames:
        chunk.append(f)
        if len(chunk) == FRAME_BATCH:
            batches.append(to_table(FrameRow, chunk))
            chunk = []
    if chunk or not batches:
        batches.append(to_table(FrameRow, chunk))
    table = pa.concat_tables(batches)
    if not table.num_rows:
        raise DatasetError(f"dataset {run.dataset!r}: no frames under {run.root} (after exclusions and subsampling)")
    return table


def list_frames(run: RunConfig) -> list[dict[str, Any]]:
    """`frame_table` as rows, for callers that want a few frames as dicts."""
    return frame_table(run).to_pylist()


__all__ = ["FRAME_BATCH", "frame_table", "list_frames"]
