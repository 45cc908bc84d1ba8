"""`oval status`: per stage, shards done / failed / pending and records failed by kind, read from markers.

Read-only and Ray-free. The fingerprints are recomputed from the run's stored config with the code that is
installed now, so the status says what a `resume` would do, including shards made stale by a code change.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

from oval.paths import display_path
from oval.pipeline.fingerprint import stage_fingerprints
from oval.pipeline.run import TABLE_FOLDERS, TABLES, load_run
from oval.pipeline.state import shard_state
from oval.rundir import Markers, RunStore, read_run_file, refuse_legacy, shard_name, unnamed_files
from oval.stages import STAGES


@dataclass
class StageStatus:
    stage: str
    shards: int
    done: int = 0
    failed: int = 0  # the stage raised on the shard; it is retried by the next label or resume
    pending: int = 0  # not computed, stale, or waiting for an upstream shard
    rows: int = 0
    records_failed: dict[str, int] = field(default_factory=dict)  # error kind -> records
    pending_reasons: dict[str, int] = field(default_factory=dict)
    runtime: dict[str, int] = field(default_factory=dict)  # "detector provider CUDAExecutionProvider" -> shards


@dataclass
class RunStatus:
    run_dir: str
    dataset: str
    proposer: str
    shards: int
    stages: list[StageStatus]
    failed_shards: list[str]
    corrupt: list[str]
    unnamed: list[str] = field(default_factory=list)  # files in table folders that no marker names

    @property
    def records_failed(self) -> int:
        return sum(sum(s.records_failed.values()) for s in self.stages)

    @property
    def complete(self) -> bool:
        return all(s.done == s.shards for s in self.stages)

    def next_step(self) -> str:
        if not self.complete:
            left = max(s.shards - s.done for s in self.stages)
            return f"{left} shard(s) not finished: run `oval resume {self.run_dir}`"
        if self.unnamed:
            return (
                f"{len(self.unnamed)} file(s) in table folders that no commit marker names (a glob would read "
                f"them): `oval resume {self.run_dir}` moves them aside"
            )
        if self.records_failed:
            return (
                f"complete; {self.records_failed} record(s) failed: `oval resume {self.run_dir} --failed-only` "
                "retries exactly those"
            )
        return "complete, nothing failed"

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "complete": self.complete, "next_step": self.next_step()}


def run_status(run_dir: str, verify: bool = False) -> RunStatus:
    """The state of every (stage, shard) of a run; `verify` also checks each committed file's sha256."""
    run = load_run(run_dir)
    store = RunStore.open(run.run_dir, create=False)
    refuse_legacy(store)
    fingerprints = stage_fingerprints(run)
    record = read_run_file(store)
    shard_ids = list(range(record.shards if record else 0))
    markers = Markers.listed(store)
    stages, failed, corrupt = [], [], []
    for cls in STAGES:
        stage = cls(run)
        table = stage.output_table
        st = StageStatus(stage=stage.name, shards=len(shard_ids))
        kinds: Counter[str] = Counter()
        reasons: Counter[str] = Counter()
        runtime: Counter[str] = Counter()
        for s in shard_ids:
            state = shard_state(markers, stage, s, fingerprints, deep=verify)
            failure = markers.failure(table, s)
            if state.action == "skip":
                st.done += 1
                st.rows += state.marker.rows
                kinds.update(state.marker.stats.get("errors_by_kind", {}))
                for role, facts in (state.marker.stats.get("runtime") or {}).items():
                    runtime.update(f"{role} {key} {value}" for key, value in sorted(facts.items()))
            elif failure and failure.fingerprint == fingerprints[table]:
                st.failed += 1
                failed.append(f"{stage.name} {shard_name(s)}: {failure.first_line}")
            else:
                st.pending += 1
                reasons["marker unreadable" if state.corrupt and not state.marker else state.reason] += 1
                if state.corrupt:
                    corrupt.append(f"{table}/{shard_name(s)}: {state.reason}")
        st.records_failed, st.pending_reasons, st.runtime = dict(kinds), dict(reasons), dict(runtime)
        stages.append(st)
    unnamed = unnamed_files(store, TABLE_FOLDERS, markers.readable(["frames", *TABLES]))
    return RunStatus(
        display_path(run.run_dir), run.dataset, run.proposer, len(shard_ids), stages, failed, corrupt, unnamed
    )


__all__ = ["RunStatus", "StageStatus", "run_status"]
