"""Listing a run's frames: the reader's frames minus excluded scenes, subsampled, limited, as Arrow."""

from __future__ import annotations

import itertools
import posixpath
from collections.abc import Callable
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from oval.config import RunConfig
from oval.datasets import DatasetError, get_reader
from oval.datasets.exclusions import exclusion_patterns, is_excluded
from oval.datasets.subsample import subsample
from oval.schemas import FrameRow, to_table

FRAME_BATCH = 65_536  # frames converted to Arrow at a time while listing


def frame_table(run: RunConfig, note: Callable[[str], None] | None = None) -> pa.Table:
    """The frames to label, as one Arrow table: the reader's listing minus excluded scenes, subsampled,
    then limited. `note` is given each line a reader has for the user about files it left out.

    The listing streams through the filters into Arrow batches, so the driver holds the frames in columnar
    form (a few hundred bytes each, against 1-2 KB as Python dicts): about 0.5 GB for 1.3 M ScanNet frames
    with poses and intrinsics."""
    excluded = exclusion_test(run)
    reader = get_reader(run.dataset)
    batches, chunk = [], []
    try:
        frames = iter(reader.frames(run.root))
        if excluded is not None:
            frames = (f for f in frames if not excluded(f.get("scene")))
        frames = subsample(frames, run.frame_step, run.min_travel)
        if run.limit is not None:
            frames = itertools.islice(frames, run.limit)
        for f in frames:
            chunk.append(f)
            if len(chunk) == FRAME_BATCH:
                batches.append(to_table(FrameRow, chunk))
                chunk = []
    except OSError as exc:
        # The dataset's storage, not the run's (an S3 endpoint that does not answer, a bucket or a disk that
        # cannot be read): named as the dataset's root, and nothing of the run is kept.
        raise DatasetError(f"dataset {run.dataset!r}: cannot list {run.root}: {exc}") from exc
    if chunk or not batches:
        batches.append(to_table(FrameRow, chunk))
    table = pa.concat_tables(batches)
    if not table.num_rows:
        raise DatasetError(f"dataset {run.dataset!r}: no frames under {run.root} (after exclusions and subsampling)")
    repeated = repeated_images(table)
    if repeated:
        more = f" and {len(repeated) - 5} more" if len(repeated) > 5 else ""
        raise DatasetError(
            f"dataset {run.dataset!r}: {len(repeated)} image(s) listed more than once under {run.root}: "
            f"{'; '.join(repeated[:5])}{more}. Each copy would be labelled as another image (its objects counted "
            "again in every report and mixture): list each image once"
        )
    if note is not None:
        for line in getattr(reader, "notes", []):  # what a reader left out of the listing (e.g. FolderReader)
            note(line)
    return table


def exclusion_test(run: RunConfig) -> Callable[[str | None], bool] | None:
    """Whether a scene is excluded under `run`'s exclusions (shipped lists, lists in the dataset root, the
    user's files); None when nothing is excluded."""
    patterns = [
        p for ps in exclusion_patterns(run.dataset, run.root, run.exclude, run.exclude_defaults).values() for p in ps
    ]
    if not patterns:
        return None
    return lambda scene: is_excluded(scene, patterns)


def repeated_images(table: pa.Table) -> list[str]:
    """The images a frame table lists more than once, each as its spellings and count, e.g. `'a.jpg' (2 rows:
    'a.jpg', './a.jpg')`. One image is one path, spelled as `posixpath.normpath` spells it, and one byte
    offset in it (the frames of a container file, a ScanNet .sens, are its offsets). Listings of files give
    each path once; a manifest can repeat a row, or name a file twice in two spellings."""
    paths = table.column("image_path").combine_chunks()
    key = paths
    odd = pc.or_(pc.match_substring(paths, "./"), pc.match_substring(paths, "//"))
    if pc.any(odd).as_py():  # rare, so normalised in Python: the rest of a 1.3M-row listing is left alone
        spelled = pc.filter(paths, odd).to_pylist()
        key = pc.replace_with_mask(paths, odd, pa.array([posixpath.normpath(p) for p in spelled], pa.string()))
    offsets = table.column("byte_offset").combine_chunks()
    if offsets.null_count < len(offsets):
        key = pc.binary_join_element_wise(key, pc.fill_null(pc.cast(offsets, pa.string()), ""), "#")
    if len(pc.unique(key)) == len(key):
        return []
    groups = (
        pa.table({"key": key, "path": paths})
        .group_by("key", use_threads=False)
        .aggregate([("path", "count"), ("path", "distinct")])
        .filter(pc.field("path_count") > 1)
        .sort_by("key")
    )
    out = []
    for count, spellings in zip(groups["path_count"].to_pylist(), groups["path_distinct"].to_pylist(), strict=True):
        each = ": " + ", ".join(map(repr, spellings)) if len(spellings) > 1 else ""
        out.append(f"{spellings[0]!r} ({count} rows{each})")
    return out


def list_frames(run: RunConfig) -> list[dict[str, Any]]:
    """`frame_table` as rows, for callers that want a few frames as dicts."""
    return frame_table(run).to_pylist()


__all__ = ["FRAME_BATCH", "frame_table", "list_frames", "repeated_images"]
