"""The label driver: resolve the run, list and commit frame shards, plan what is missing, run it, summarise.

Resume is the default: every invocation plans from what is on disk (markers and checksums), so after a
crash, a kill or a failed shard, running the same command again computes exactly what is missing.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console

from oval.config import RunConfig, overlay_config
from oval.datasets import DatasetError
from oval.datasets.listing import exclusion_test, frame_table
from oval.paths import display_path
from oval.pipeline.changes import frames_lines, lost_images, repaired_line, superseded_lines
from oval.pipeline.fingerprint import fingerprint_inputs, fingerprint_parts, fingerprints_of
from oval.pipeline.frames import TABLES, FrameCommit, commit_frames, drop_table_shard, same_listing
from oval.pipeline.progress import MarkerProgress
from oval.pipeline.quiet import native_stderr_to
from oval.pipeline.state import ShardState, shard_state
from oval.pipeline.summary import RunSummary, summarize
from oval.rundir import (
    COMMITS,
    LOGS,
    RUN_FILE,
    SUMMARY_FILE,
    Markers,
    RunConflict,
    RunFile,
    RunStore,
    ShardCorrupt,
    begin_epoch,
    check_identity,
    marker_file,
    migrate,
    read_failure,
    read_run_file,
    record_failure,
    remove_temp_files,
    run_lock,
    set_aside,
    shard_name,
    unnamed_files,
)
from oval.rundir.compact import compact, current_compaction
from oval.stages import STAGES

TABLE_FOLDERS = ["frames", *TABLES, *(f"errors/{s.name}" for s in STAGES)]  # folders that hold only shard files


@dataclass
class Plan:
    states: dict[str, dict[int, ShardState]]  # stage -> shard -> what it needs
    corrupt: list[str] = field(default_factory=list)  # 'table/shard-N: why'; their markers dropped (unless --plan)
    # table -> the fingerprints its superseded shards were made under, counted (those shards are deleted)
    superseded: dict[str, Counter[str]] = field(default_factory=dict)

    def pending(self, stage: str) -> list[int]:
        return [s for s, st in self.states[stage].items() if st.action != "skip"]

    @property
    def stages_to_run(self) -> list[str]:
        first = next((i for i, s in enumerate(STAGES) if self.pending(s.name)), None)
        return [] if first is None else [s.name for s in STAGES[first:]]

    @property
    def shards_to_run(self) -> list[int]:
        return sorted({s for stage in self.states for s in self.pending(stage)})


def plan(
    store: RunStore,
    run: RunConfig,
    shard_ids: list[int],
    fingerprints: dict[str, str],
    retry_failed: bool = False,
    deep: bool = True,
    markers: Markers | None = None,
    apply: bool = True,
) -> Plan:
    """What each (stage, shard) needs, from the markers and (with `deep`) the content of every committed file:
    its sha256, or on S3 the MD5 that the listing's ETag gives without a download.

    A corrupt file or an unreadable marker loses its marker here, so it is recomputed and no worker trusts it
    on a size match; a shard made under another fingerprint is deleted with its errors. Without `apply`
    (`oval label --plan`) nothing is removed: `markers` only forgets them, so the plan is the same.
    Files are hashed on a thread pool: hashing releases the GIL, and on object storage the reads overlap.
    """
    stages = [cls(run) for cls in STAGES]
    markers = markers or Markers.listed(store)

    def one(shard_id: int) -> tuple[int, dict[str, ShardState], list[str], dict[str, str]]:
        # A shard's stages are decided in order, upstream first; shards are independent of each other.
        states, corrupt, superseded = {}, [], {}
        for stage in stages:
            table = stage.output_table
            state = shard_state(markers, stage, shard_id, fingerprints, retry_failed, deep)
            if state.corrupt:
                corrupt.append(f"{table}/{shard_name(shard_id)}: {state.reason}")
                if apply:
                    store.remove(marker_file(table, shard_id))
                markers.forget(table, shard_id)
            elif state.stale:
                old = markers.get(table, shard_id)  # read by shard_state: from the snapshot
                superseded[table] = old.fingerprint if old is not None else ""
                # Superseded by a new config: removed now, so a table never holds two configs' rows, even
                # while (or if) the recomputation is interrupted.
                if apply:
                    drop_table_shard(store, table, shard_id, markers)
                else:
                    markers.forget(table, shard_id)
            states[stage.name] = state
        return shard_id, states, corrupt, superseded

    result = Plan(states={s.name: {} for s in stages})
    with ThreadPoolExecutor(max_workers=8) as pool:
        for shard_id, states, corrupt, superseded in pool.map(one, shard_ids):
            for name, state in states.items():
                result.states[name][shard_id] = state
            result.corrupt.extend(corrupt)
            for table, old in superseded.items():
                result.superseded.setdefault(table, Counter())[old] += 1
    return result


def needs_work(
    store: RunStore, run: RunConfig, shard_id: int, fingerprints: dict[str, str], markers: Markers | None = None
) -> bool:
    """True if any stage of the shard recorded failed records, failed as a whole, or is not up to date.

    The `--failed-only` set. It must include shards that are merely behind: a `--failed-only` run that was
    interrupted after merging a shard's retried records into one table leaves the later tables with stale
    inputs and no errors left to find them by. Checked by size only (no sha256), so it stays cheap."""
    markers = markers or Markers(store)
    for cls in STAGES:
        stage = cls(run)
        table = stage.output_table
        state = shard_state(markers, stage, shard_id, fingerprints)
        if state.action != "skip" or state.marker.errors > 0:
            return True
        failure = markers.failure(table, shard_id)
        if failure and failure.fingerprint == fingerprints[table]:
            return True
    return False


def write_run_file(
    store: RunStore,
    run: RunConfig,
    fingerprints: dict[str, str],
    shard_ids: list[int],
    parts: dict[str, dict[str, Any]] | None = None,
) -> None:
    """run.json; `parts` (`fingerprint_parts`) lets the next plan say why a table is computed again."""
    record = RunFile(**fingerprint_inputs(run), fingerprints=fingerprints, shards=len(shard_ids), inputs=parts or {})
    store.write_bytes_atomic(RUN_FILE, record.model_dump_json(indent=1).encode())


def load_run(run_dir: str, config_file: str | None = None, ray_address: str | None = None) -> RunConfig:
    """The config a run directory was made with (its run.json), with a config file's values on top, and
    `ray_address` instead of the stored one when given."""
    if "://" not in run_dir and not os.path.isdir(run_dir):
        raise RunConflict(f"{run_dir}: no such run directory")
    record = read_run_file(RunStore.open(run_dir, create=False))
    if record is None:
        raise RunConflict(f"{run_dir}/{RUN_FILE}: missing; is this an OVAL run directory?")
    # The directory given wins over the stored one, so a run moved elsewhere still resumes in place.
    where = run_dir if "://" in run_dir else os.path.abspath(run_dir)
    run = overlay_config({**record.config, "run_dir": where}, config_file)
    return run.model_copy(update={"ray_address": ray_address}) if ray_address else run


def _exclusions(run: RunConfig, commit: FrameCommit) -> Callable[[str | None], bool] | None:
    """Whether the run's exclusions name a scene, read only where images are no longer listed."""
    return exclusion_test(run) if commit.gone_scenes or commit.unlisted_scenes else None


def _frame_shards(
    store: RunStore,
    run: RunConfig,
    fingerprints: dict[str, str],
    reuse: bool,
    epoch: int,
    markers: Markers,
    console: Console,
    previous: RunFile | None,
    apply: bool,
    guard: bool,
) -> FrameCommit:
    if reuse:  # resume: the frame list is already committed, so the dataset need not be listed again
        ids = list(range(previous.shards if previous else 0))
        current = [markers.current("frames", s, fingerprints["frames"]) for s in ids]
        if ids and all(m is not None and not markers.files_problem(m) for m in current):
            return FrameCommit(shards=ids, images=sum(m.rows for m in current if m is not None))

    def note(line: str) -> None:
        console.print(f"[yellow]{line}[/yellow]", soft_wrap=True, highlight=False)

    def check(commit: FrameCommit) -> None:
        # Images gone under the listing's same config: the dataset changed under the run, or part of it is
        # out of reach for now (an unmounted disk); a run does not delete what was computed from them unasked.
        lost = lost_images(commit, _exclusions(run, commit)) if guard and apply else None
        if lost:
            raise RunConflict(
                f"{display_path(run.run_dir)}: {lost}; this run stopped before deleting any. If part of the dataset "
                "cannot be reached now (a disk not mounted, a folder being copied), fix that and run again; if those "
                "images are gone for good, run again with --dataset-changed (--plan shows what it replaces)"
            )

    frames = frame_table(run, note)
    return commit_frames(store, run, frames, fingerprints["frames"], epoch, markers, apply, check)


def _tidy(store: RunStore, console: Console, markers: Markers) -> None:
    """Before planning, under the lock: the old layout moved, temp files and unnamed files out of the tables."""
    moved = migrate(store)
    if moved:
        console.print(
            f"[yellow]moved {moved} commit marker(s) of an older OVAL to {store.path(COMMITS)}/[/yellow]",
            soft_wrap=True,
            highlight=False,
        )
    remove_temp_files(store)
    named = markers.readable(["frames", *TABLES])
    unnamed = unnamed_files(store, TABLE_FOLDERS, named)
    for line in set_aside(store, unnamed):
        console.print(
            f"[yellow]moved aside a file no commit marker names: {line}[/yellow]", soft_wrap=True, highlight=False
        )
    if unnamed and markers.listing is not None:
        for folder in TABLE_FOLDERS:
            markers.listing.forget(folder)


def _record_faults(store: RunStore, faults: list[str], fingerprints: dict[str, str], epoch: int) -> None:
    """A worker that could not write its shard's failure record left it to the driver: try once more here
    (the driver may sit on another disk); a fault the disk still refuses is only reported."""
    from oval.pipeline.worker import parse_fault

    for fault in faults:
        what, table, shard_id, _ = parse_fault(fault)
        if table not in fingerprints or read_failure(store, table, shard_id):
            continue
        try:
            record_failure(store, table, shard_id, fingerprints[table], what, epoch)
        except OSError:
            pass


def _save_index(markers: Markers) -> None:
    """Keep the markers this driver read for the next one (S3); failing to is only a cost, never an error."""
    try:
        markers.save_index()
    except OSError:
        pass


def _compact(
    store: RunStore, fingerprints: dict[str, str], shard_ids: list[int], markers: Markers, console: Console
) -> None:
    """The final step of a complete run: its report tables compacted (`oval.rundir.compact`), unless the
    compaction on disk was made from this very state. Failing to compact costs reports speed, never the run."""
    if markers.listing is None:
        return
    current = current_compaction(store, fingerprints, markers.listing)
    if current is not None and current.keeps_shard_rows() and current.error_rows is not None:
        return  # made from this very state (a record from before shard_rows or error_rows is made again)
    # Every table's markers, not only the compacted tables': the record counts each one's error rows.
    chosen = {t: [markers.current(t, s, fingerprints[t]) for s in shard_ids] for t in fingerprints}
    if any(m is None for ms in chosen.values() for m in ms):
        return  # not complete after all (a marker vanished since the summary): nothing to compact
    started = time.perf_counter()
    try:
        record = compact(store, fingerprints, chosen)  # type: ignore[arg-type]
    except (OSError, ShardCorrupt) as exc:
        console.print(f"[yellow]not compacted for reports ({exc}); they read the shards[/yellow]", soft_wrap=True)
        return
    rows = {t: sum(record.files[rel].rows for rel in rels) for t, rels in record.tables.items()}
    console.print(
        f"compacted {', '.join(f'{t} ({n:,} rows)' for t, n in rows.items())} of {len(shard_ids):,} shards into "
        f"{len(record.files)} files for reports in {time.perf_counter() - started:.1f} s",
        highlight=False,
        soft_wrap=True,
    )


def label(
    run: RunConfig,
    console: Console | None = None,
    retry_failed: bool = False,
    failed_only: bool = False,
    plan_only: bool = False,
    dataset_changed: bool = False,
) -> RunSummary:
    """Label a dataset into `run.run_dir`, computing whatever is not committed yet.

    `plan_only` lists the dataset, commits new frame shards where it replaces none and plans, but starts no
    Ray, deletes nothing and computes nothing: the summary's `planned` says what a run would compute.

    A listing that no longer lists images this run labelled, under the config that listed them, stops the run
    before it deletes anything computed from them (`RunConflict`), unless `dataset_changed` says the dataset
    really changed.

    `retry_failed` also retries the records (and shards) that failed before; `failed_only` plans only the
    shards that have failures or are behind (see `needs_work`). A fault of the machine met by a worker
    (full disk, read-only folder, no permission) is in `summary.faults`; other shards' work is kept.
    """
    from oval.pipeline.execute import check_reachable, run_stages, stage_pools

    console = console or Console(stderr=True)
    started = time.perf_counter()
    local = "://" not in run.run_dir
    created = local and not os.path.exists(run.run_dir)
    store = RunStore.open(run.run_dir)
    try:
        with run_lock(store):
            previous = read_run_file(store)  # read once: the identity check, the plan's reasons, a dry run
            check_identity(store, run, previous)
            markers = Markers.listed(store)  # the planning snapshot: one listing per folder
            _tidy(store, console, markers)
            epoch = begin_epoch(store)
            parts = fingerprint_parts(run)
            fingerprints = fingerprints_of(parts)
            config = fingerprint_inputs(run)["config"]
            guard = same_listing(previous, config) and not dataset_changed
            frames = _frame_shards(
                store, run, fingerprints, retry_failed, epoch, markers, console, previous, not plan_only, guard
            )
            shard_ids = frames.shards
            # A plan changes nothing a run made: run.json keeps the config `oval resume` would use, unless
            # this is a new run, or the same config over the same frame shards (a grown listing's new ones
            # may have been committed just now). A key outside the fingerprints (e.g. --limit) counts too.
            same = previous is not None and previous.fingerprints == fingerprints and previous.config == config
            if not plan_only or previous is None or (same and not frames.kept and not frames.unlisted):
                write_run_file(store, run, fingerprints, shard_ids, parts)
            candidates = (
                [s for s in shard_ids if needs_work(store, run, s, fingerprints, markers)]
                if failed_only
                else shard_ids
            )
            work = plan(
                store, run, candidates, fingerprints, retry_failed or failed_only, markers=markers, apply=not plan_only
            )
            # A plan that kept frame shards a run replaces, or did not commit new ones beside them: a run
            # commits each and computes all of its stages.
            for ids, why in ((frames.kept, "frames replaced"), (frames.uncommitted, "not computed yet")):
                for shard_id in ids:
                    for states in work.states.values():
                        states[shard_id] = ShardState("full", why)
            order = {s.output_table: i for i, s in enumerate(STAGES)}
            superseded = dict(sorted(work.superseded.items(), key=lambda item: order[item[0]]))
            excluded = _exclusions(run, frames)
            changes = frames_lines(frames, previous, parts, fingerprints, excluded) + [
                (line, "deleted, computing again")
                for line in superseded_lines(superseded, previous, parts, fingerprints)
            ]
            problems: list[str] = []
            if plan_only:
                summary = summarize(store, run, shard_ids, fingerprints, time.perf_counter() - started, [], 0, markers)
                summary.images = frames.images  # the listing's, also where a run replaces the committed shards
                summary.planned = {
                    name: dict(Counter(st.reason for st in states.values() if st.action != "skip"))
                    for name, states in work.states.items()
                }
                summary.superseded = [line for line, _ in changes]
                summary.stops = (lost_images(frames, excluded) if guard else None) or ""
                for problem in work.corrupt:  # its marker is kept: a plan removes nothing
                    console.print(f"[yellow]a run recomputes {problem}[/yellow]", soft_wrap=True, highlight=False)
                summary.repaired = [repaired_line(problem, kept, plan=True) for problem, kept in frames.repaired]
                _save_index(markers)
                return summary
            for problem in work.corrupt:
                console.print(f"[yellow]recomputing {problem}[/yellow]", soft_wrap=True, highlight=False)
            repaired = [repaired_line(problem, kept, plan=False) for problem, kept in frames.repaired]
            for line in repaired:
                console.print(f"[yellow]{line}[/yellow]", soft_wrap=True, highlight=False)
            for line, done in changes:
                console.print(f"[yellow]{line}: {done}[/yellow]", soft_wrap=True, highlight=False)
            if work.stages_to_run:
                tables = {s.output_table: s.name for s in STAGES if s.name in work.stages_to_run}
                # Ray's native log goes beside the run when it is local; on object storage, to the temp dir.
                log_dir = os.path.join(store.root, LOGS) if store.is_local else tempfile.gettempdir()
                # Asked before fd 2 is redirected: inside, stderr is the log file and never a terminal.
                interactive, width = console.is_terminal, console.width
                address = run.ray_address or os.environ.get("RAY_ADDRESS")
                if address:  # before the bars are drawn: an address nothing answers at is a usage error
                    check_reachable(address)
                where = f"Ray at {address}" if address else "a local Ray instance"
                console.print(
                    f"{len(work.shards_to_run)} of {len(shard_ids)} shards to compute; starting {where} and "
                    f"{len(stage_pools(run, work.stages_to_run))} stage worker pool(s)...",
                    highlight=False,
                    soft_wrap=True,
                )
                with native_stderr_to(os.path.join(log_dir, "ray.log")) as terminal:
                    live = (
                        Console(file=terminal, force_terminal=interactive, width=width, quiet=console.quiet)
                        if console.file is sys.stderr
                        else console
                    )
                    with MarkerProgress(
                        store, tables, fingerprints, shard_ids, live, work.shards_to_run, events=True
                    ) as progress:
                        problems = run_stages(
                            run,
                            fingerprints,
                            work.stages_to_run,
                            work.shards_to_run,
                            retry_failed or failed_only,
                            epoch,
                            progress,
                        )
            if work.stages_to_run:  # the workers changed the run: a new snapshot for the summary
                markers = Markers.listed(store)
            summary = summarize(
                store,
                run,
                shard_ids,
                fingerprints,
                time.perf_counter() - started,
                work.shards_to_run,
                len(work.corrupt),
                markers,
            )
            summary.superseded = [line for line, _ in changes]
            summary.repaired = repaired
            _save_index(markers)
            summary.faults = sorted({p.split(": ", 1)[1] for p in problems if p.startswith("fault: ")})
            _record_faults(store, summary.faults, fingerprints, epoch)
            summary.fenced = sum(p.startswith("fenced: ") for p in problems)
            if summary.complete:
                _compact(store, fingerprints, shard_ids, markers, console)
            # What the run found, for scripts and dashboards; written last, after every marker it counts.
            store.write_bytes_atomic(SUMMARY_FILE, json.dumps(summary.to_dict(), indent=1).encode())
            return summary
    except (DatasetError, RunConflict, ValueError):
        # A command rejected before it committed anything leaves nothing behind: no run directory, no .lock.
        if created and not store.list_dir(COMMITS + "/frames"):
            shutil.rmtree(run.run_dir, ignore_errors=True)
        raise
