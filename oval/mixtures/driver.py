"""`oval mix`: build a mixture from labeled runs, one Ray task per mixture shard, committed and resumable.

The driver lists the committed annotations shards of every run, groups consecutive ones of a run into
mixture shards of about `objects_per_shard` rows (a task, a commit and the column-wise build's fixed
costs are then paid per thousands of examples, not per 32 images), counts images per dataset for the
weighting, and hands each group to a Ray task; the examples themselves never pass through the driver, so
memory stays flat in the number of examples. A rerun with the same recipe and inputs skips committed
shards; a changed recipe or input recomputes everything and removes the old shards.
"""

from __future__ import annotations

import bisect
import json
import os
import tempfile
import time
from typing import Any

import numpy as np
from rich.console import Console

from oval import __version__
from oval.config import MixConfig
from oval.ids import stable_hash
from oval.mixtures.build import BUILD_VERSION
from oval.mixtures.paths import common_root, prefix_under
from oval.mixtures.shard import EXAMPLES, conversations_file, mix_units
from oval.mixtures.weighting import dataset_factors
from oval.pipeline.changes import config_changes
from oval.pipeline.progress import MarkerProgress
from oval.pipeline.quiet import native_stderr_to
from oval.reports.db import report_connection
from oval.reports.runs import ReportError, open_run, refuse_container_frames, run_compaction, table_files
from oval.rundir import (
    LOGS,
    Markers,
    RunStore,
    begin_epoch,
    data_file,
    drop_shard,
    marked_shards,
    migrate,
    run_lock,
)
from oval.rundir.compact import row_group_starts

MANIFEST = "manifest.json"


def _units(
    run_dirs: list[str], objects_per_shard: int
) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, list[int]]]:
    """The mixture's units (one mixture shard each), the inputs for the manifest, and for each compacted
    run where the row groups of its compacted annotations start."""
    units, inputs, row_groups = [], {}, {}
    for run_dir in run_dirs:
        run_dir = run_dir if "://" in run_dir else os.path.abspath(run_dir)
        rd = open_run(run_dir)
        record = rd.run_file
        root = record.config.get("root") if record else None
        if record is None or "annotations" not in record.fingerprints or not root:
            raise ReportError(f"{run_dir}/run.json: not an OVAL run (no annotations fingerprint or root)")
        # A complete run ends compacted: its annotations are then read from a few large files, and which
        # shards exist and how many rows each has comes from the compaction record, not 40k markers.
        compaction = run_compaction(rd)
        if compaction is not None and not compaction.keeps_shard_rows():
            compaction = None  # a record from before shard_rows: read the shards
        if compaction is not None:
            shards = list(rd.shard_ids)
            rows = dict(zip(shards, compaction.shard_rows["annotations"], strict=True))
        else:
            shards = rd.coverage("annotations").complete
            rows = {s: rd.current("annotations", s).files[data_file("annotations", s)].rows for s in shards}
        if not shards:
            raise ReportError(f"{run_dir}/annotations: no complete shards (has the run finished?)")
        refuse_container_frames(run_dir, "a trainer")
        inputs[run_dir] = {
            "dataset": record.config.get("dataset"),
            "proposer": record.config.get("proposer"),
            "fingerprints": record.fingerprints,
            "shards_used": len(shards),
            "shards_missing": len(rd.shard_ids) - len(shards),
        }
        fingerprint = record.fingerprints["annotations"]
        if compaction is not None:
            row_groups[run_dir] = row_group_starts(rd.store, compaction, "annotations")
            starts = dict(zip(shards, np.cumsum([0] + [rows[s] for s in shards[:-1]]).tolist(), strict=True))
        for group in _groups(shards, rows, objects_per_shard):
            unit = {"run": run_dir, "root": root, "shard_ids": group, "annotations_fp": fingerprint}
            if compaction is not None:
                unit["compacted"] = {
                    "state": compaction.state,
                    "start": starts[group[0]],
                    "rows": [rows[s] for s in group],
                }
            units.append(unit)
    for index, unit in enumerate(units):
        unit["index"] = index
    return units, inputs, row_groups


def _tasks(units: list[dict[str, Any]], row_groups: dict[str, list[int]]) -> list[list[dict[str, Any]]]:
    """The pending units as Ray tasks: one per unit read from shard files; one per row group of a compacted
    run for the units whose rows start in it, so each row group is decoded once (and from its start)."""
    tasks: list[list[dict[str, Any]]] = []
    last: tuple[str, int] | None = None
    for unit in units:
        if "compacted" not in unit:
            tasks.append([unit])
            last = None
            continue
        key = (unit["run"], bisect.bisect_right(row_groups[unit["run"]], unit["compacted"]["start"]) - 1)
        if key != last:
            tasks.append([])
            last = key
        tasks[-1].append(unit)
    return tasks


def _groups(shards: list[int], rows: dict[int, int], objects_per_shard: int) -> list[list[int]]:
    """Consecutive shards, each group closed once it holds `objects_per_shard` rows (the last may hold fewer)."""
    groups: list[list[int]] = [[]]
    held = 0
    for s in shards:
        groups[-1].append(s)
        held += rows[s]
        if held >= objects_per_shard:
            groups.append([])
            held = 0
    return [g for g in groups if g]


def _images_per_dataset(run_dirs: list[str]) -> dict[str, int]:
    con = report_connection(*run_dirs)
    files = [f for r in run_dirs for f in table_files(r, "annotations")]
    rows = con.execute(
        "SELECT dataset, count(DISTINCT image_id) FILTER (WHERE verdict = 'accept') "
        "FROM read_parquet(?, union_by_name = true) GROUP BY 1",
        [files],
    ).fetchall()
    return {d: int(n) for d, n in rows}


def _mix_task(
    units_json: str, cfg_json: str, factors: dict[str, float], out: str, fingerprint: str, epoch: int
) -> int:
    return mix_units(json.loads(units_json), MixConfig.model_validate_json(cfg_json), factors, out, fingerprint, epoch)


def _replaced(store: RunStore, out: str, shards: int, cfg: MixConfig, inputs: dict[str, Any]) -> str:
    """The line saying that the mixture in `out` is being built again, and as far as its manifest tells why."""
    try:
        before = store.read_json(MANIFEST)
    except ValueError:
        before = None
    reasons = []
    if isinstance(before, dict):
        reasons = [f"recipe {line}" for line in config_changes(before.get("recipe", {}), cfg.model_dump(mode="json"))]
        if before.get("inputs") != inputs:
            reasons.append("its input runs changed")
    why = f" ({'; '.join(reasons[:3])}{'; ...' if len(reasons) > 3 else ''})" if reasons else ""
    return f"{out}: {shards} mixture shard{'s' if shards != 1 else ''} of another recipe or input deleted{why}"


def build_mixture(
    run_dirs: list[str],
    out: str,
    cfg: MixConfig,
    console: Console | None = None,
    ray_address: str | None = None,
    image_root: str | None = None,
    absolute_paths: bool = False,
) -> dict[str, Any]:
    """Build (or finish) the mixture in `out`; returns the manifest written to `out/manifest.json`.

    Image paths are relative to `image_root` (default: the deepest folder holding every run's dataset
    root; see `paths.py`), or full paths with `absolute_paths`."""
    from oval.pipeline.execute import init_ray, run_tasks

    console = console or Console(stderr=True)
    started = time.perf_counter()
    units, inputs, row_groups = _units(run_dirs, cfg.objects_per_shard)
    base = None
    if not absolute_paths:
        base = image_root if image_root is not None else common_root([u["root"] for u in units])
        base = base if "://" in base else os.path.abspath(base)
        for unit in units:
            unit["prefix"] = prefix_under(unit["root"], base)
    images = _images_per_dataset([u for u in inputs])
    factors = dataset_factors(images, cfg)
    fingerprint = stable_hash(
        "mixture",
        BUILD_VERSION,
        cfg.model_dump_json(),
        json.dumps({r: i["fingerprints"] for r, i in inputs.items()}, sort_keys=True),
        json.dumps([(u["run"], u["shard_ids"]) for u in units]),
        json.dumps(factors, sort_keys=True),
        json.dumps([base, absolute_paths]),
        length=32,
    )
    store = RunStore.open(out)
    with run_lock(store):  # one writer per mixture folder; its workers are fenced by the epoch
        epoch = begin_epoch(store)
        migrate(store)
        markers = Markers(store)
        # A different recipe or input: its shards must not mix with these.
        old = [
            s
            for s in marked_shards(store, EXAMPLES)
            if not markers.current(EXAMPLES, s, fingerprint) or s >= len(units)
        ]
        if old:
            console.print(f"[yellow]{_replaced(store, out, len(old), cfg, inputs)}[/yellow]", soft_wrap=True)
        for shard in old:
            drop_shard(store, EXAMPLES, shard, also=[conversations_file(shard)])
            markers.forget(EXAMPLES, shard)
        pending = [u for u in units if not markers.current(EXAMPLES, u["index"], fingerprint)]
        if pending:
            interactive, width = console.is_terminal, console.width  # before fd 2 points at the log file
            # Ray's native log beside the mixture when it is local; on object storage, in the temp dir.
            log_dir = os.path.join(store.root, LOGS) if store.is_local else tempfile.gettempdir()
            with native_stderr_to(os.path.join(log_dir, "ray.log")) as terminal:
                init_ray(ray_address)
                live = Console(file=terminal, force_terminal=interactive, width=width)
                with MarkerProgress(
                    store, {EXAMPLES: "mix"}, {EXAMPLES: fingerprint}, [u["index"] for u in units], live
                ):
                    # Ray tasks of one CPU each: the build is CPU-bound, and a task costs far less than a Ray
                    # Data map over the same items (measured: 22 against 29 CPU-s for 40,000 dense examples on
                    # 2 cores).
                    shared = (cfg.model_dump_json(), factors, out if "://" in out else store.root, fingerprint, epoch)
                    calls = {str(t[0]["index"]): (json.dumps(t), *shared) for t in _tasks(pending, row_groups)}
                    for _shard, _examples in run_tasks(_mix_task, calls, num_cpus=1):
                        pass  # each task commits its own shard; the progress display reads the markers
        from oval.mixtures.stats import mixture_stats

        manifest = {
            "oval_version": __version__,
            "recipe": cfg.model_dump(mode="json"),
            "seed": cfg.seed,
            "fingerprint": fingerprint,
            "inputs": inputs,
            "images_per_dataset": images,
            "factors": factors,
            "image_root": base,
            "image_paths": "absolute" if absolute_paths else "relative",
            "shards": len(units),
            "shards_computed": len(pending),
            "seconds": round(time.perf_counter() - started, 2),
        }
        manifest["stats"] = mixture_stats(out, manifest)
        store.write_bytes_atomic(MANIFEST, json.dumps(manifest, indent=1).encode())
    return manifest


__all__ = ["MANIFEST", "build_mixture"]
