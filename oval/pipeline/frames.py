"""The frame shards of a run: the dataset's listing placed into shards and committed, and what a changed
listing replaces.

A frame shard is the input of every stage of its shard, so replacing one (its images changed, the shard size
changed, the listing shrank past it) deletes every table's shard computed from it. A run does so and says
how many, after a `check` the driver gives (`oval label` refuses to lose images listed under the same listing
config, `LISTING_KEYS`). `oval label --plan` (`apply=False`) replaces nothing a run made: it commits new frame
shards only where the run directory holds nothing and nothing else is replaced, and its markers snapshot
forgets the rest, so the plan it prints is the run's.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import pyarrow as pa

from oval.config import RunConfig
from oval.datasets import image_root
from oval.datasets.sizes import SizeReader
from oval.ids import stable_hash
from oval.rundir import (
    COMMITS,
    BadMarker,
    Marker,
    Markers,
    RunFile,
    RunStore,
    ShardCorrupt,
    check_epoch,
    commit_shard,
    data_file,
    drop_shard,
    encode_parquet,
    errors_file,
    failure_file,
    marker_file,
    read_committed,
)
from oval.schemas import FrameRow, to_table
from oval.sharding import assign_shards
from oval.sharding.split import split_frames
from oval.stages import STAGES

TABLES = [s.output_table for s in STAGES]
STAGE_OF = {s.output_table: s.name for s in STAGES}
# The config keys `oval.datasets.listing.frame_table` lists by: the same values, and images no longer listed
# mean that the dataset changed under the run (or part of it cannot be reached now).
LISTING_KEYS = ("dataset", "root", "exclude", "exclude_defaults", "frame_step", "min_travel", "limit")


def same_listing(previous: RunFile | None, config: dict[str, Any]) -> bool:
    """Whether `config` (a run's, as JSON) lists the dataset as the run.json `previous` records it did."""
    return previous is not None and all(previous.config.get(k) == config.get(k) for k in LISTING_KEYS)


@dataclass
class FrameCommit:
    """What committing a listing did to the frame shards (or, for a plan, what a run would do)."""

    shards: list[int]  # the shard ids that hold frames now
    images: int = 0  # frames in the listing
    # Committed frame shards replaced, counted by the fingerprint they were made under.
    replaced: Counter[str] = field(default_factory=Counter)
    # Images of the replaced shards of this fingerprint no longer listed (by scene), and new ones placed there.
    gone_scenes: Counter[str | None] = field(default_factory=Counter)
    added: int = 0
    damaged: int = 0  # replaced because their files no longer match their markers (same images)
    # Shards whose files no longer match their markers, which the listing rebuilds to the very bytes their
    # markers record: written again, and what was computed from them stays (the problem, and how many
    # stage shards were kept).
    repaired: list[tuple[str, int]] = field(default_factory=list)
    unlisted: int = 0  # frame shards no frame is listed in any more (past the end, or a hole)
    unlisted_scenes: Counter[str | None] = field(default_factory=Counter)  # the images those held, by scene
    dropped: int = 0  # shards of the stage tables computed from the replaced ones
    unlisted_dropped: int = 0  # shards of the stage tables computed from the unlisted ones
    kept: list[int] = field(default_factory=list)  # plan only: shards a run replaces, left as they are
    uncommitted: list[int] = field(default_factory=list)  # plan only: new shards it did not commit beside those

    @property
    def gone(self) -> int:
        return self.gone_scenes.total()

    @property
    def unlisted_images(self) -> int:
        return self.unlisted_scenes.total()


def _errors(table: str, shard_id: int) -> list[str]:
    """The errors file a stage commits beside its shard of `table` (none for frames)."""
    return [errors_file(STAGE_OF[table], shard_id)] if table in STAGE_OF else []


def _owned(table: str, shard_id: int) -> list[str]:
    """The files of a (table, shard): marker, failure record, data file and its stage's errors file."""
    return [
        marker_file(table, shard_id),
        failure_file(table, shard_id),
        data_file(table, shard_id),
        *_errors(table, shard_id),
    ]


def holds(markers: Markers, table: str, shard_id: int) -> bool:
    """Whether the run directory holds any file of the (table, shard), from the snapshot's listings (True when
    there are none to ask)."""
    if markers.listing is None:
        return True
    return any(markers.listing.file(rel) for rel in _owned(table, shard_id))


def _marked(markers: Markers, table: str, shard_id: int) -> bool:
    """Whether the (table, shard) has a commit marker, from the snapshot's listings."""
    return markers.listing is None or markers.listing.file(marker_file(table, shard_id)) is not None


def drop_table_shard(store: RunStore, table: str, shard_id: int, markers: Markers | None = None) -> None:
    """Drop a shard of a pipeline table, with the errors file its stage committed beside it. With a listed
    `markers` snapshot, a shard of which the listings show nothing costs no request, and the snapshot
    forgets what was dropped."""
    if markers is not None and not holds(markers, table, shard_id):
        return
    drop_shard(store, table, shard_id, _errors(table, shard_id))
    if markers is not None:
        markers.forget(table, shard_id)


def _existing_frames(
    store: RunStore, markers: Markers, fingerprint: str
) -> tuple[dict[int, list[str]], dict[int, list[str | None]]]:
    """The image ids and scenes of every frame shard committed under `fingerprint`, by shard (each frame shard
    is read)."""
    ids: dict[int, list[str]] = {}
    scenes: dict[int, list[str | None]] = {}
    for shard_id in markers.shards("frames"):
        marker = markers.current("frames", shard_id, fingerprint)
        if marker is None:
            continue
        try:
            table = read_committed(store, data_file("frames", shard_id), marker)
        except ShardCorrupt:
            continue
        ids[shard_id] = table.column("image_id").to_pylist()
        scenes[shard_id] = table.column("scene").to_pylist()
    return ids, scenes


def _ids_hash(ids: list[str], positions: list[int]) -> str:
    return stable_hash(*(ids[i] for i in positions), length=32)


def _frame_table(frames: pa.Table, positions: list[int], sizes: SizeReader) -> pa.Table:
    """A frame shard's table: the listing's rows at `positions`, with the image sizes read from the headers."""
    rows = frames.take(positions).to_pylist()  # only a shard being committed becomes dicts
    sizes.fill(rows)
    return to_table(FrameRow, rows)


def _rebuilt(frames: pa.Table, positions: list[int], sizes: SizeReader, marker: Marker) -> pa.Table | None:
    """A damaged frame shard's table from the listing when it gives the shard back byte for byte (the stage
    shards recorded those bytes' sha256 as their input, so they were computed from exactly it); else None."""
    table = _frame_table(frames, positions, sizes)
    return table if hashlib.sha256(encode_parquet(table)).hexdigest() == marker.data_sha else None


def _same_assignment(markers: Markers, ids: list[str], fingerprint: str, shard_size: int) -> list[list[int]] | None:
    """The shards of `ids` when the committed frame shards are exactly the fresh split of this listing (each
    marker records the hash of its image ids), without reading a frame shard; None when they are not."""
    fresh = split_frames(range(len(ids)), shard_size)
    if markers.shards("frames") != list(range(len(fresh))):
        return None
    for shard_id, positions in enumerate(fresh):
        marker = markers.current("frames", shard_id, fingerprint)
        if marker is None or marker.stats.get("ids_hash") != _ids_hash(ids, positions):
            return None
    return fresh


def _old_fingerprint(markers: Markers, shard_id: int) -> str:
    """The fingerprint the committed frame shard was made under ('' when its marker is unreadable or gone)."""
    try:
        marker = markers.get("frames", shard_id)
    except BadMarker:
        return ""
    return marker.fingerprint if marker is not None else ""


def _downstream(markers: Markers, shard_id: int) -> int:
    """Shards of the stage tables at `shard_id` with a commit marker."""
    return sum(_marked(markers, table, shard_id) for table in TABLES)


def commit_frames(
    store: RunStore,
    run: RunConfig,
    frames: pa.Table,
    fingerprint: str,
    epoch: int | None = None,
    markers: Markers | None = None,
    apply: bool = True,
    check: Callable[[FrameCommit], None] | None = None,
) -> FrameCommit:
    """Commit each frame shard whose content changed, and invalidate everything computed from it; without
    `apply` (a plan), replace nothing (module docstring). `check` is given what the listing replaces before
    anything is written or deleted, and may refuse it by raising.

    Where the frame list is the one committed (a rerun), this costs the listings and no read of a frame
    shard; the shards to commit are written from a thread pool (on object storage each is a few round trips).

    A shard whose files no longer match its marker is rebuilt from the listing; when that gives the very bytes
    its marker records, it is written again and the shards computed from it stay (`FrameCommit.repaired`)."""
    # One header reader for the whole call; it reads only for shards being committed or checked, so a rerun
    # reads none.
    with SizeReader(image_root(run.dataset, run.root), run.allow_outside_root) as sizes:
        return _commit_frames(
            store, run, frames, fingerprint, epoch, markers or Markers.listed(store), apply, check, sizes
        )


def _commit_frames(
    store: RunStore,
    run: RunConfig,
    frames: pa.Table,
    fingerprint: str,
    epoch: int | None,
    markers: Markers,
    apply: bool,
    check: Callable[[FrameCommit], None] | None,
    sizes: SizeReader,
) -> FrameCommit:
    ids = frames.column("image_id").to_pylist()
    existing: dict[int, list[str]] | None = None
    scenes: dict[int, list[str | None]] = {}
    shards = _same_assignment(markers, ids, fingerprint, run.shard_size)
    if shards is None:  # the listing changed (or an earlier OVAL made the shards): place frames stably
        existing, scenes = _existing_frames(store, markers, fingerprint)
        shards = assign_shards(ids, existing, run.shard_size)
    while shards and not shards[-1]:
        shards.pop()
    result = FrameCommit(shards=[s for s, positions in enumerate(shards) if positions], images=len(ids))
    # (shard id, positions, ids hash, the rebuilt table of a repaired shard: None where the stage shards go)
    todo: list[tuple[int, list[int], str, pa.Table | None]] = []
    combined: list[pa.Table] = []

    def contiguous() -> pa.Table:
        # One contiguous table, made once: `take` on a chunked table concatenates its chunks first, which for
        # 40k shards of a 1.3M-frame listing would copy the whole listing 40k times.
        if not combined:
            combined.append(frames.combine_chunks())
        return combined[0]

    for shard_id, positions in enumerate(shards):
        if not positions:  # a hole no new frame filled: nothing may linger there, and nothing is committed
            continue
        ids_hash = _ids_hash(ids, positions)
        marker = markers.current("frames", shard_id, fingerprint)
        same = marker is not None and marker.stats.get("ids_hash") == ids_hash
        problem = markers.files_problem(marker) if same else None
        if same and not problem:
            continue
        downstream = _downstream(markers, shard_id)
        rebuilt = _rebuilt(contiguous(), positions, sizes, marker) if same and downstream else None
        if rebuilt is not None:
            result.repaired.append((problem, downstream))
            if apply:
                todo.append((shard_id, positions, ids_hash, rebuilt))
            continue
        if _marked(markers, "frames", shard_id) or downstream:
            result.dropped += downstream
            if same:
                result.damaged += 1
            else:
                result.replaced[_old_fingerprint(markers, shard_id)] += 1
            if not same and existing is not None and shard_id in existing:
                before, now = set(existing[shard_id]), {ids[i] for i in positions}
                result.added += len(now - before)
                result.gone_scenes.update(
                    sc for iid, sc in zip(existing[shard_id], scenes[shard_id], strict=True) if iid not in now
                )
            if not apply:  # a run replaces it; this plan leaves it and plans as if it were gone
                result.kept.append(shard_id)
                for table in ["frames", *TABLES]:
                    markers.forget(table, shard_id)
                continue
        todo.append((shard_id, positions, ids_hash, None))
    # Shards past the end (the frame list shrank) and holes must not linger in any table.
    holes = [shard_id for shard_id, positions in enumerate(shards) if not positions]
    beyond = {s for table in ["frames", *TABLES] for s in markers.shards(table) if s >= len(shards)}
    unlisted = []
    for shard_id in sorted({*holes, *beyond}):
        # A hole is dropped whether or not it has a marker: a writer killed after its rename leaves a file.
        if not any(holds(markers, table, shard_id) for table in ["frames", *TABLES]):
            continue
        unlisted.append(shard_id)
        if any(_marked(markers, table, shard_id) for table in ["frames", *TABLES]):  # not only a killed writer's file
            result.unlisted += 1
            result.unlisted_dropped += _downstream(markers, shard_id)
            result.unlisted_scenes.update(scenes.get(shard_id, []))
    if check is not None:
        check(result)
    if not apply and (result.kept or result.unlisted):
        # A plan commits new frame shards only where a run replaces nothing: never a new layout beside the old.
        result.uncommitted = [shard_id for shard_id, _, _, _ in todo]
        todo = []
    frames = contiguous() if todo else frames
    # The driver commits its frame shards under its lock (flock or S3 lease): the epoch is checked once
    # before and once after them rather than twice per shard (two GETs each on object storage).
    check_epoch(store, epoch)

    def commit(job: tuple[int, list[int], str, pa.Table | None]) -> None:
        shard_id, positions, ids_hash, table = job
        if table is None:  # a replaced shard: what was computed from it goes, and the listing gives its rows
            for name in TABLES:
                drop_table_shard(store, name, shard_id, markers)
            table = _frame_table(frames, positions, sizes)
        marker = commit_shard(
            store,
            "frames",
            shard_id,
            fingerprint,
            {data_file("frames", shard_id): table},
            {"rows": table.num_rows, "ids_hash": ids_hash},
            epoch=epoch,
            fence=False,
            replaces=markers.listing is None or markers.listing.file(marker_file("frames", shard_id)) is not None,
        )
        markers.forget("frames", shard_id)
        markers.committed(marker)  # the plan that follows need not read it back

    with ThreadPoolExecutor(max_workers=8) as pool:
        list(pool.map(commit, todo))
    check_epoch(store, epoch)
    if todo and markers.listing is not None:  # listed again when next asked: new markers and files
        for folder in (f"{COMMITS}/frames", "frames"):
            markers.listing.forget(folder)
    for shard_id in unlisted:
        for table in ["frames", *TABLES]:
            if apply:
                drop_table_shard(store, table, shard_id, markers)
            else:
                markers.forget(table, shard_id)
    return result


__all__ = [
    "LISTING_KEYS",
    "STAGE_OF",
    "TABLES",
    "FrameCommit",
    "commit_frames",
    "drop_table_shard",
    "holds",
    "same_listing",
]
