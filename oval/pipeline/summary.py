"""The end-of-run summary, computed with DuckDB over the complete shards only.

A shard counts as complete only when every table's marker is current and its inputs are the ones it was
computed from (the same decision `oval status` and the planner make, `pipeline/state.py`), so a run whose
`--failed-only` merge was interrupted half-way never reports itself finished.
"""

from __future__ import annotations

import functools
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import duckdb

from oval.config import RunConfig
from oval.paths import display_path
from oval.pipeline.state import shard_state
from oval.rundir import Marker, Markers, RunStore, shard_name
from oval.stages import STAGES

if TYPE_CHECKING:
    import pyarrow.dataset as pads


@dataclass
class RunSummary:
    run_dir: str
    images: int
    images_labeled: int
    objects: int
    accept: int
    reject: int
    skip: int
    failed_images: int
    failed_records: dict[str, dict[str, int]] = field(default_factory=dict)  # stage -> kind -> count
    # stage -> the records its committed shards handled, failed ones included: images for propose, objects for
    # the stages after it (an object that failed in one stage is not a record of the next).
    records: dict[str, int] = field(default_factory=dict)
    seconds_per_stage: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    shards: int = 0
    shards_run: int = 0
    shards_incomplete: int = 0  # shards where some stage is not current (missing, stale inputs, corrupt)
    failed_shards: list[str] = field(default_factory=list)  # 'stage shard-N: error', one per failed shard
    corrupt_recomputed: int = 0
    faults: list[str] = field(default_factory=list)  # machine faults met by workers (full disk, ...), one line each
    fenced: int = 0  # commits refused because a newer driver took the run over
    planned: dict[str, dict[str, int]] | None = None  # `--plan`: stage -> why -> shards it would compute
    superseded: list[str] = field(default_factory=list)  # per table: shards made under another fingerprint, and why
    # Frame shards whose files no longer matched their markers, written again from the listing to the same
    # bytes: nothing computed from them was deleted ("file: problem: what was done" each).
    repaired: list[str] = field(default_factory=list)
    stops: str = ""  # plan only: why a run would stop before it deletes anything (images no longer listed)

    @property
    def complete(self) -> bool:
        """Every shard of every stage is committed and nothing refused a write."""
        return not (self.failed_shards or self.shards_incomplete or self.faults or self.fenced)

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON-ready data (`oval label --json`, `R/summary.json`)."""
        data = {k: v for k, v in asdict(self).items() if k != "planned" or v is not None}
        return {**data, "complete": self.complete, "objects_per_image": round(self.objects_per_image, 3)}

    @property
    def objects_per_image(self) -> float:
        return self.objects / self.images_labeled if self.images_labeled else 0.0

    def failed_shares(self) -> list[tuple[str, int, int]]:
        """(stage, failed records, records) for each stage with failures, in pipeline order: `oval label` exits 1
        where a share is above `max_failed_fraction`, so a judge that answered few objects fails the run as
        surely as images that do not decode."""
        return [
            (stage, sum(kinds.values()), self.records.get(stage, 0))
            for stage, kinds in self.failed_records.items()
            if sum(kinds.values())
        ]


def _files(store: RunStore, markers: list[Marker], folder: str) -> list[str]:
    return [store.path(rel) for m in markers for rel in m.files if rel.startswith(folder + "/")]


def _scan(store: RunStore, files: list[str]) -> pads.Dataset:
    """The files as one Arrow dataset on the run's own filesystem, for DuckDB to scan: the same code reads a
    local run and one on object storage (DuckDB's own S3 support, httpfs, is an extension OVAL cannot
    assume)."""
    import pyarrow.dataset as pads  # here, not at the top: it imports pandas, a third of every command's start

    return pads.dataset(files, filesystem=store.fs, format="parquet")


def failed_shards(markers: Markers, shard_ids: list[int], fingerprints: dict[str, str]) -> list[str]:
    """One line per (stage, shard) that failed as a whole under the current config."""
    out = []
    for stage in STAGES:
        for s in shard_ids:
            failure = markers.failure(stage.output_table, s)
            if failure and failure.fingerprint == fingerprints[stage.output_table]:
                out.append(f"{stage.name} {shard_name(s)}: {failure.first_line}")
    return out


Counts = tuple[dict[str, int], int, int, dict[str, dict[str, int]]]  # verdicts, objects, images, failed records


def _count_markers(stages: list, complete: dict[str, list[Marker]]) -> Counts:
    """Verdicts, objects, labeled images and failed records by stage and kind, from the markers' counters:
    on object storage a rerun's summary then reads no data file. An image lives in one shard, so the
    shards' distinct images add up."""
    annotations = complete["annotations"]
    counts = {v: sum(m.stats.get(v, 0) for m in annotations) for v in ("accept", "reject", "skip")}
    failed: dict[str, dict[str, int]] = {}
    for stage in stages:
        kinds: Counter[str] = Counter()
        for m in complete[stage.output_table]:
            kinds.update(m.stats["errors_by_kind"])
        if kinds:
            failed[stage.name] = dict(sorted(kinds.items()))
    return counts, sum(m.rows for m in annotations), sum(m.stats["images"] for m in annotations), failed


def _count_files(store: RunStore, stages: list, complete: dict[str, list[Marker]]) -> Counts:
    """Verdicts, objects, labeled images and failed records by stage and kind, read from the shards' files."""
    data = _files(store, complete["annotations"], "annotations")
    errors = [f for s in stages for f in _files(store, complete[s.output_table], "errors")]
    con = duckdb.connect()
    counts = {"accept": 0, "reject": 0, "skip": 0}
    objects = labeled = 0
    if data:
        con.register("annotations", _scan(store, data))
        for verdict, n in con.execute("select verdict, count(*) from annotations group by 1").fetchall():
            counts[verdict] = n
        objects, labeled = con.execute("select count(*), count(distinct image_id) from annotations").fetchall()[0]
    failed: dict[str, dict[str, int]] = {}
    if errors:
        con.register("errors", _scan(store, errors))
        q = "select stage, error_kind, count(*) from errors group by 1, 2 order by 1, 2"
        for stage, kind, n in con.execute(q).fetchall():
            failed.setdefault(stage, {})[kind] = n
    return counts, objects, labeled, failed


def summarize(
    store: RunStore,
    run: RunConfig,
    shard_ids: list[int],
    fingerprints: dict[str, str],
    wall: float,
    shards_run: list[int],
    corrupt_recomputed: int = 0,
    markers: Markers | None = None,
) -> RunSummary:
    markers = markers or Markers.listed(store)
    stages = [cls(run) for cls in STAGES]
    complete: dict[str, list[Marker]] = {s.output_table: [] for s in stages}
    incomplete = 0
    for s in shard_ids:
        states = [shard_state(markers, stage, s, fingerprints) for stage in stages]
        incomplete += any(st.action != "skip" for st in states)
        for stage, st in zip(stages, states, strict=True):
            if st.action == "skip":
                complete[stage.output_table].append(st.marker)
    frames = [m for s in shard_ids if (m := markers.current("frames", s, fingerprints["frames"]))]
    images = sum(m.rows for m in frames)
    counts_from_markers = all("images" in m.stats for m in complete["annotations"]) and all(
        "errors_by_kind" in m.stats for s in stages for m in complete[s.output_table]
    )
    # Markers of an earlier OVAL lack some counters: then they are counted from the data files.
    count = _count_markers if counts_from_markers else functools.partial(_count_files, store)
    counts, objects, labeled, failed = count(stages, complete)
    # Every propose error is one image: it failed to decode or its proposer call failed.
    failed_images = sum(failed.get("propose", {}).values())
    records = {
        s.name: images
        if s.name == "propose"
        else sum(m.rows for m in complete[s.output_table]) + sum(failed.get(s.name, {}).values())
        for s in stages
    }
    seconds = {s.name: round(sum(m.stats.get("seconds", 0.0) for m in complete[s.output_table]), 2) for s in stages}
    return RunSummary(
        run_dir=display_path(run.run_dir),
        images=images,
        images_labeled=labeled,
        objects=objects,
        accept=counts["accept"],
        reject=counts["reject"],
        skip=counts["skip"],
        failed_images=failed_images,
        failed_records=failed,
        records=records,
        seconds_per_stage=seconds,
        wall_seconds=round(wall, 2),
        shards=len(shard_ids),
        shards_run=len(shards_run),
        shards_incomplete=incomplete,
        failed_shards=failed_shards(markers, shard_ids, fingerprints),
        corrupt_recomputed=corrupt_recomputed,
    )


__all__ = ["RunSummary", "failed_shards", "summarize"]
