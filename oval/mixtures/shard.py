"""Consecutive annotations shards of one run become one shard of a mixture (structured rows + conversations)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from oval.config import MixConfig
from oval.mixtures.build import OBJECT_COLUMNS, build_examples
from oval.mixtures.paths import relative_image
from oval.mixtures.serialize import conversation_lines
from oval.mixtures.weighting import repeats
from oval.rundir import Markers, RunStore, commit_shard, data_file, read_committed
from oval.rundir.compact import read_compacted_rows, read_compaction
from oval.rundir.layout import COMPACTED_FILE

EXAMPLES = "examples"
CONVERSATIONS = "conversations"


def conversations_file(index: int) -> str:
    return data_file(CONVERSATIONS, index, "jsonl")


def image_uri(root: str, rel: str) -> str:
    return f"{root.rstrip('/')}/{rel}" if "://" in root else os.path.join(root, rel)


def _images(table: pa.Table, unit: dict[str, Any], cfg: MixConfig, factors: dict[str, float]) -> list[dict[str, Any]]:
    """The images of one annotations shard, in order of first appearance, each with its path in the mixture
    and the repeat numbers its dataset's weighting gives it."""
    # dictionary_encode numbers the ids in order of first appearance, so each id's first row is found at once.
    codes = pc.dictionary_encode(table.column("image_id").combine_chunks()).indices.to_numpy(zero_copy_only=False)
    _, rows = np.unique(codes, return_index=True)
    firsts = table.select(["image_id", "dataset", "image_path"]).take(pa.array(rows))
    ids, datasets, paths = (firsts.column(c).to_pylist() for c in ("image_id", "dataset", "image_path"))
    prefix = unit.get("prefix")
    images = []
    for image_id, dataset, path in zip(ids, datasets, paths, strict=True):
        images.append(
            {
                "image_id": image_id,
                "dataset": dataset,
                "run": unit["run"],
                "image_path": relative_image(prefix, path) if prefix is not None else image_uri(unit["root"], path),
                "repeats": range(repeats(image_id, factors.get(dataset, 1.0), cfg.seed)),
            }
        )
    return images


def _shard_tables(unit: dict[str, Any]) -> list[pa.Table]:
    """The unit's annotations rows, one table per source shard: each shard file verified against its marker."""
    run = RunStore.open(unit["run"], create=False)
    source_markers = Markers(run)
    tables = []
    for shard_id in unit["shard_ids"]:
        source = source_markers.current("annotations", shard_id, unit["annotations_fp"])
        if source is None:
            raise FileNotFoundError(f"{unit['run']}/annotations: shard {shard_id} is not committed")
        tables.append(read_committed(run, data_file("annotations", shard_id), source, columns=OBJECT_COLUMNS))
    return tables


def _split(table: pa.Table, rows: list[int]) -> list[pa.Table]:
    """`table` cut into consecutive slices of `rows` rows (zero-copy)."""
    starts = np.concatenate([[0], np.cumsum(rows)]).astype(int)
    return [table.slice(int(a), int(b - a)) for a, b in zip(starts[:-1], starts[1:], strict=True)]


def mix_units(
    units: list[dict[str, Any]],
    cfg: MixConfig,
    factors: dict[str, float],
    out: str,
    fingerprint: str,
    epoch: int | None = None,
) -> int:
    """`mix_shard` for consecutive units of one run. Units read from a compacted run (`unit['compacted']`)
    share one read of their rows: the compacted files are read once, from the first unit's first row to the
    last unit's last, and each unit takes its slice; returns the examples of all of them."""
    compacted = [u["compacted"] for u in units if "compacted" in u]
    shared = None
    if compacted:
        run_dir = units[0]["run"]  # a task's compacted units are one row group of one run (driver._tasks)
        run = RunStore.open(run_dir, create=False)
        record = read_compaction(run)
        if record is None or record.state != compacted[0]["state"]:
            raise FileNotFoundError(
                f"{run_dir}/{COMPACTED_FILE}: the compaction changed since `oval mix` planned this mixture"
            )
        begin, end = compacted[0]["start"], compacted[-1]["start"] + sum(compacted[-1]["rows"])
        shared = read_compacted_rows(run, record, "annotations", begin, end, list(OBJECT_COLUMNS))
    done = 0
    for unit in units:
        if shared is not None and "compacted" in unit:
            part = unit["compacted"]
            tables = _split(shared.slice(part["start"] - compacted[0]["start"], sum(part["rows"])), part["rows"])
        else:
            tables = _shard_tables(unit)
        done += mix_shard(unit, cfg, factors, out, fingerprint, epoch, tables=tables)
    return done


def mix_shard(
    unit: dict[str, Any],
    cfg: MixConfig,
    factors: dict[str, float],
    out: str,
    fingerprint: str,
    epoch: int | None = None,
    tables: list[pa.Table] | None = None,
) -> int:
    """Build and commit mixture shard `unit['index']` from consecutive annotations shards of one run (each
    built on its own, so an example never depends on the grouping); returns its examples. `tables` are the
    unit's rows, one table per source shard, when the caller has read them (default: its shard files)."""
    store = RunStore.open(out)
    marker = Markers(store).current(EXAMPLES, unit["index"], fingerprint)
    if marker:
        return marker.rows  # committed by an earlier or retried attempt
    tables = _shard_tables(unit) if tables is None else tables
    shard_images: list[dict[str, Any]] = []
    for table in tables:
        shard_images += _images(table, unit, cfg, factors)
    # Built in one call, but each source shard's label edits draw on its own descriptions (`groups`), so an
    # example never depends on how shards are grouped.
    groups = np.repeat(np.arange(len(tables)), [t.num_rows for t in tables])
    examples = build_examples(pa.concat_tables(tables, promote_options="default"), shard_images, cfg, groups=groups)
    images = len(shard_images)
    first, last = unit["shard_ids"][0], unit["shard_ids"][-1]
    commit_shard(
        store,
        EXAMPLES,
        unit["index"],
        fingerprint,
        {
            data_file(EXAMPLES, unit["index"]): examples,
            conversations_file(unit["index"]): conversation_lines(examples),
        },
        {
            "rows": examples.num_rows,
            "images": images,
            "source": f"{unit['run']}#{first}" if first == last else f"{unit['run']}#{first}-{last}",
            "source_shards": len(unit["shard_ids"]),
        },
        epoch=epoch,
    )
    return examples.num_rows


__all__ = ["CONVERSATIONS", "EXAMPLES", "conversations_file", "image_uri", "mix_shard", "mix_units"]
