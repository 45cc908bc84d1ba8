"""One stage on one shard: decide, read committed inputs, decode pixels once, process, commit. No Ray here.

`ShardWorker` is what a Ray actor holds (see `execute.py`), and what tests call directly. A shard is
computed in full, or as a delta that computes only some records and merges them with the committed rows
(see `state.py`); either way the output is sorted into the stage's record order, so a shard assembled
over several runs is byte-for-byte what one uninterrupted run writes.
"""

from __future__ import annotations

import errno
import logging
import time
import traceback
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from oval.adapters import build_adapters
from oval.adapters.base import ReportsRuntime
from oval.adapters.retry import NOT_SERVED, UNANSWERED, EndpointDown
from oval.config import EndpointConfig, RunConfig
from oval.datasets import image_root
from oval.imaging import ImageDecodeError, read_image
from oval.paths import InsideRoot, UnsafePath
from oval.pipeline.state import MAX_LINEAGE, ShardState, shard_state
from oval.rundir import (
    Fenced,
    Markers,
    RunStore,
    ShardCorrupt,
    clear_failure,
    commit_shard,
    data_file,
    errors_file,
    marker_file,
    read_committed,
    record_failure,
    shard_name,
)
from oval.schemas import ErrorRow, to_table
from oval.stages import STAGES, ShardBatch, Stage

log = logging.getLogger(__name__)
Images = dict[str, np.ndarray | ImageDecodeError]  # decoded pixels (or why not) by image id
STAGES_BY_NAME = {s.name: s for s in STAGES}
# Faults of the machine, not of the data: every shard would hit them, so they stop the run with one clear
# line (see `machine_fault`) instead of being recorded shard after shard as if the shard were at fault.
MACHINE_ERRNOS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
}


def fault_line(what: str, table: str, shard_id: int, where: str) -> str:
    """One machine fault as a worker reports it to the driver (a tab-separated line; see `parse_fault`)."""
    return "\t".join((what, table, str(shard_id), where))


def parse_fault(line: str) -> tuple[str, str, int, str]:
    """(what, table, shard id, file) of a `fault_line`."""
    what, table, shard_id, where = line.split("\t", 3)
    return what, table, int(shard_id), where


def machine_fault(exc: BaseException) -> OSError | None:
    """The OSError behind `exc` if it is a fault of the machine (full disk, read-only, no permission)."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in MACHINE_ERRNOS:
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


class MissingInput(Exception):
    """An upstream shard a stage needs is not committed under the expected fingerprint."""


def load_table(store: RunStore, table: str, shard_id: int, fingerprint: str, rel: str | None = None) -> pa.Table:
    """A committed file of `table`'s shard (its data file unless `rel` names another), verified first.

    A file that fails verification loses its marker, so the next run recomputes it instead of tripping on it.
    """
    marker = Markers(store).current(table, shard_id, fingerprint)
    if marker is None:
        raise MissingInput(f"{store.path(table, shard_name(shard_id))}: not committed for the current config")
    try:
        return read_committed(store, rel or data_file(table, shard_id), marker)
    except ShardCorrupt:
        store.remove(marker_file(table, shard_id))
        raise


def _keep(table: pa.Table, column: str, values: set[str]) -> pa.Table:
    return table.filter(pc.is_in(table.column(column), pa.array(sorted(values), pa.string())))


def _with_metadata(table: pa.Table, extra: dict[str, str]) -> pa.Table:
    if not extra:
        return table
    merged = {**(table.schema.metadata or {}), **{k.encode(): v.encode() for k, v in extra.items()}}
    return table.replace_schema_metadata(merged)


class RecordTicker:
    """`batch.progress` while a worker has someone to tell: counts the records a stage reports done and
    posts the count at most every `every` seconds (a shard's commit says the rest)."""

    def __init__(
        self, post: Callable[[str, int, int, int], None], table: str, shard_id: int, total: int, every: float = 1.0
    ) -> None:
        self.post, self.table, self.shard_id, self.total, self.every = post, table, shard_id, total, every
        self.done, self._last = 0, time.monotonic()

    def __call__(self, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        now = time.monotonic()
        if now - self._last >= self.every:
            self._last = now
            try:
                self.post(self.table, self.shard_id, self.done, self.total)
            except Exception as exc:  # progress is a convenience, never a reason to fail a shard
                log.warning("could not post progress for %s shard %d: %s", self.table, self.shard_id, exc)


def _order(records: list[str]) -> dict[str, int]:
    order: dict[str, int] = {}
    for i, key in enumerate(records):
        order.setdefault(key, i)
    return order


class ShardWorker:
    """Holds one stage with its adapters (set up once) and runs it shard by shard."""

    def __init__(
        self,
        stage_name: str,
        run: RunConfig,
        fingerprints: dict[str, str],
        retry_failed: bool = False,
        epoch: int | None = None,
    ) -> None:
        self.run = run
        self.epoch = epoch
        self.fingerprints = fingerprints
        self.retry_failed = retry_failed
        self.store = RunStore.open(run.run_dir)
        self.image_root = image_root(run.dataset, run.root)
        self.check_paths = "://" not in self.image_root and not run.allow_outside_root
        self.stage: Stage = STAGES_BY_NAME[stage_name](run)
        self.adapters = build_adapters(self.stage.adapter_kinds, run)
        self.stage.setup(self.adapters)
        # Told of every commit, and of records done while a shard works (the live progress board, when the
        # driver has one); neither ever fails a shard.
        self.on_commit: Callable[[str, int, dict[str, Any]], None] | None = None
        self.on_progress: Callable[[str, int, int, int], None] | None = None
        self.progress_every = 1.0  # seconds between two posts of a shard's records done

    def _images(
        self, frames: list[dict[str, Any]], wanted: set[str] | None, shared: Images | None = None
    ) -> tuple[Images, int]:
        """The decoded images of `frames` (those in `wanted`), and how many were decoded here: an image already
        in `shared` (decoded by a stage before, in the same worker) is taken from it, and a decoded one is
        added to it. Decoded frames are read-only arrays, so no stage can change another's pixels."""
        images: Images = {}
        decoded = 0
        inside = InsideRoot(self.image_root) if self.check_paths else None
        for frame in frames:
            if wanted is not None and frame["image_id"] not in wanted:
                continue
            if shared is not None and frame["image_id"] in shared:
                images[frame["image_id"]] = shared[frame["image_id"]]
                continue
            decoded += 1
            try:
                if inside is not None:  # a symlink in the dataset must not lead the run to files outside it
                    try:
                        inside.resolve(frame["image_path"], "image_path")
                    except UnsafePath as exc:
                        raise ImageDecodeError("unsafe_path", f"{frame['image_path']}: {exc}") from exc
                images[frame["image_id"]] = read_image(
                    self.image_root, frame["image_path"], frame.get("byte_offset"), frame.get("byte_length")
                )
            except ImageDecodeError as exc:
                images[frame["image_id"]] = exc
            if shared is not None:
                shared[frame["image_id"]] = images[frame["image_id"]]
        return images, decoded

    def run_shard(self, shard_id: int, shared_images: Images | None = None) -> dict[str, Any]:
        """Bring one shard of the stage up to date. Returns what happened; raises nothing a shard can cause.

        `shared_images` is the shard's decoded images that stages run one after the other in this worker
        share (see `resources.fuse`): this stage takes what an earlier one decoded and adds what it decodes.

        `action` is skip, blocked, full, delta, failed (the stage raised: recorded, retried by the next run),
        fault (the machine refused a write: `fault` holds one line for the user) or fenced (a newer driver
        owns the run: nothing was written)."""
        stage = self.stage
        try:
            state = shard_state(Markers(self.store), stage, shard_id, self.fingerprints, self.retry_failed)
        except OSError as exc:  # the run directory itself is unreadable: the driver reports it
            return self._fault(shard_id, stage.output_table, exc)
        outcome = {"shard_id": shard_id, "stage": stage.name, "action": state.action, "reason": state.reason}
        if state.action in ("skip", "blocked"):
            return outcome
        table = stage.output_table
        try:
            self._compute(shard_id, state, shared_images)
            clear_failure(self.store, table, shard_id)
        except Fenced as exc:
            return {**outcome, "action": "fenced", "reason": str(exc)}
        except Exception as exc:  # a bug or a broken input must cost this shard only, never the run
            error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}"
            log.error("%s shard %d failed: %s", stage.name, shard_id, error)
            if machine_fault(exc):
                return self._fault(shard_id, table, exc)
            try:
                record_failure(self.store, table, shard_id, self.fingerprints[table], error, self.epoch)
            except Fenced as fenced:
                return {**outcome, "action": "fenced", "reason": str(fenced)}
            except OSError as write_error:  # the record itself cannot be written: the driver reports both
                return self._fault(shard_id, table, write_error)
            return {**outcome, "action": "failed", "reason": f"{type(exc).__name__}: {exc}"}
        return outcome

    def _fault(self, shard_id: int, table: str, exc: BaseException) -> dict[str, Any]:
        cause = machine_fault(exc) or exc
        what = MACHINE_ERRNOS.get(getattr(cause, "errno", None), type(cause).__name__)
        where = getattr(cause, "filename", None) or self.store.root
        try:  # the failure record, if the disk still takes a few hundred bytes; the driver reports it anyway
            record_failure(
                self.store, table, shard_id, self.fingerprints.get(table, ""), f"{what}: {cause}", self.epoch
            )
        except Exception:
            pass
        fault = fault_line(what, table, shard_id, str(where))
        return {"shard_id": shard_id, "stage": self.stage.name, "action": "fault", "reason": what, "fault": fault}

    def _unserved_shard(self, errors: list[dict[str, Any]]) -> str:
        """Why a shard none of whose records its model servers served fails as a whole. Fewer requests than
        `retry.down_after` (a small shard, a trial run with --limit) can all go unanswered without the endpoint
        being taken as down, and an endpoint set up wrong (HTTP 401, 403, 404) answers every request: either way
        every record of the run became a recorded failure of a run that ended complete, with exit 0. That is an
        outage or a config mistake, not data: the next run computes the shard again."""
        servers = sorted(
            {
                a.endpoint.base_url
                for a in self.adapters.values()
                if isinstance(getattr(a, "endpoint", None), EndpointConfig)
            }
        )
        where = f" from {', '.join(servers)}" if servers else ""
        first = errors[0]["message"][:200]
        if all(e["error_kind"] in UNANSWERED for e in errors):
            return (
                f"none of the {len(errors)} records of this shard got an answer{where} (the first: {first}); this "
                "shard is left for the next run (`oval resume RUN` once the server answers)"
            )
        return (
            f"every one of the {len(errors)} records of this shard was refused{where} (the first: {first}): a wrong "
            "base_url, model name or API key in the models config? This shard is left for the next run"
        )

    def _restrict(self, batch: ShardBatch, todo: set[str]) -> tuple[ShardBatch, set[str]]:
        """The part of `batch` needed to recompute `todo`, and the records whose old output it replaces."""
        stage = self.stage
        tables = dict(batch.tables)
        if stage.retry_scope == "record":
            if stage.primary == "frames":
                frames = [f for f in batch.frames if f[stage.record_key] in todo]
            else:
                frames = batch.frames
                tables = {
                    t: _keep(tbl, stage.record_key, todo) if stage.record_key in tbl.column_names else tbl
                    for t, tbl in tables.items()
                }
            return ShardBatch(batch.shard_id, frames, tables), todo
        # Image scope: every record of each affected image, with all of that image's context.
        image_of: dict[str, str] = {}
        for tbl in tables.values():
            if {"object_id", "image_id"} <= set(tbl.column_names):
                image_of.update(
                    zip(tbl.column("object_id").to_pylist(), tbl.column("image_id").to_pylist(), strict=True)
                )
        images = {image_of[k] for k in todo if k in image_of}
        objects = {o for o, i in image_of.items() if i in images}
        tables = {
            t: _keep(tbl, "image_id", images) if "image_id" in tbl.column_names else _keep(tbl, "object_id", objects)
            for t, tbl in tables.items()
        }
        frames = [f for f in batch.frames if f["image_id"] in images]
        return ShardBatch(batch.shard_id, frames, tables), objects | todo

    def _compute(self, shard_id: int, state: ShardState, shared_images: Images | None = None) -> None:
        stage, store, fps = self.stage, self.store, self.fingerprints
        table, key = stage.output_table, stage.record_key
        data_rel, errors_rel = data_file(table, shard_id), errors_file(stage.name, shard_id)
        started, cpu_started = time.perf_counter(), time.process_time()
        frames = load_table(store, "frames", shard_id, fps["frames"]).to_pylist()
        tables = {t: load_table(store, t, shard_id, fps[t]) for t in stage.reads}
        batch = ShardBatch(shard_id=shard_id, frames=frames, tables=tables)
        records = stage.records(batch)
        old_rows: list[dict[str, Any]] = []
        old_errors: list[dict[str, Any]] = []
        replaced: set[str] = set()
        if state.action == "delta":
            old_rows = load_table(store, table, shard_id, fps[table]).to_pylist()
            old_errors = load_table(store, table, shard_id, fps[table], errors_rel).to_pylist()
            todo = {e["record_id"] for e in old_errors} if state.retry_failed else set()
            if state.changed:  # records new in the input: neither computed nor failed before
                seen = {r[key] for r in old_rows} | {e["record_id"] for e in old_errors}
                todo |= set(records) - seen
            batch, replaced = self._restrict(batch, todo & set(records))
        if self.on_progress is not None:
            work = len(stage.records(batch)) if state.action == "delta" else len(records)  # delta: restricted
            batch.progress = RecordTicker(self.on_progress, table, shard_id, work, self.progress_every)
        if stage.needs_pixels:
            # Decode only images that still have work: an image with no objects is not decoded again.
            wanted = set(batch.tables[stage.reads[0]].column("image_id").to_pylist()) if stage.reads else None
            batch.images, decoded = self._images(batch.frames, wanted, shared_images)
        result = stage.process(batch)
        if stage.needs_pixels:
            result.count("images_decoded", decoded)
        errors = [{**e, "stage": stage.name, "shard_id": shard_id} for e in result.errors]
        if errors and len(result.rows) <= result.unrequested and all(e["error_kind"] in NOT_SERVED for e in errors):
            raise EndpointDown(self._unserved_shard(errors))
        if state.action == "delta":
            tried = Counter()
            for e in old_errors:
                if e["record_id"] in replaced:
                    tried[e["record_id"]] += e["attempts"]
            for e in errors:  # attempts add up over retries, so a user sees how hard a record was tried
                e["attempts"] += tried[e["record_id"]]
            rows = [r for r in old_rows if r[key] not in replaced] + result.rows
            errors = [e for e in old_errors if e["record_id"] not in replaced] + errors
        else:
            rows = result.rows
        order = _order(records)
        rows.sort(key=lambda r: order.get(r[key], len(order)))
        errors.sort(key=lambda e: (order.get(e["record_id"], len(order)), e["record_id"]))
        old = state.marker if state.action == "delta" else None
        stats = self._stats(rows, errors, result.stats, old.stats if old else {})
        stats["records"] = len(records)  # what the live bars count: images for propose, objects after it
        stats.update(stage.shard_stats(rows))
        before = old.stats if old else {}
        stats["seconds"] = round(before.get("seconds", 0.0) + time.perf_counter() - started, 4)
        # CPU time of this worker process (its Ray threads included, so an upper bound): what the benchmark's
        # projection to 1.3M images charges each stage, independent of how many actors shared the cores. A
        # worker with several shards in flight cannot tell whose CPU it was, so it records none.
        if self.run.resources.pool(stage.name).shards_in_flight == 1:
            stats["cpu_seconds"] = round(before.get("cpu_seconds", 0.0) + time.process_time() - cpu_started, 4)
        runtime = {k: a.runtime() for k, a in sorted(self.adapters.items()) if isinstance(a, ReportsRuntime)}
        if any(runtime.values()):  # e.g. {"detector": {"provider": "CUDAExecutionProvider"}}
            stats["runtime"] = {k: v for k, v in runtime.items() if v}
        lineage = [*old.lineage, old.data_sha][-MAX_LINEAGE:] if old else []
        commit_shard(
            store,
            table,
            shard_id,
            fps[table],
            {
                data_rel: _with_metadata(to_table(stage.output_model, rows), stage.file_metadata()),
                errors_rel: to_table(ErrorRow, errors),
            },
            stats,
            inputs=state.inputs,
            lineage=lineage,
            epoch=self.epoch,
        )
        if self.on_commit is not None:
            try:
                self.on_commit(table, shard_id, stats)
            except Exception as exc:  # progress is a convenience: the commit above is what counts
                log.warning("could not post progress for %s shard %d: %s", table, shard_id, exc)

    @staticmethod
    def _stats(
        rows: list[dict[str, Any]], errors: list[dict[str, Any]], new: dict[str, int], old: dict[str, Any]
    ) -> dict[str, Any]:
        """Counters of the whole shard: stage counters add up over deltas; what rows can tell is recounted."""
        stats: dict[str, Any] = {k: v for k, v in old.items() if isinstance(v, int) and not isinstance(v, bool)}
        for k, v in new.items():
            stats[k] = stats.get(k, 0) + v
        stats.update(rows=len(rows), errors=len(errors))
        stats["errors_by_kind"] = dict(Counter(e["error_kind"] for e in errors))
        return stats


__all__ = [
    "MACHINE_ERRNOS",
    "MissingInput",
    "RecordTicker",
    "ShardWorker",
    "fault_line",
    "load_table",
    "machine_fault",
    "parse_fault",
]
