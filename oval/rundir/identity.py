"""What a run directory is *for*: resuming into it with its dataset, root or proposer changed would mix
meanings, so a second run with another identity is refused before anything is written."""

from __future__ import annotations

from typing import Any

from oval.rundir.fence import RunConflict
from oval.rundir.layout import RUN_FILE
from oval.rundir.marker import RunFile
from oval.rundir.store import RunStore

IDENTITY_KEYS = ("dataset", "root", "proposer")


def check_identity(store: RunStore, run: Any, previous: RunFile | None) -> None:
    """Raise `RunConflict` naming each key that differs between `run` and the run the directory was made for
    (`previous`, its run.json as `read_run_file` gives it; None for a new run)."""
    if previous is None:
        return
    old = previous.config
    diffs = [f"{k}: {old.get(k)!r} -> {getattr(run, k)!r}" for k in IDENTITY_KEYS if old.get(k) != getattr(run, k)]
    if diffs:
        raise RunConflict(
            f"{store.path(RUN_FILE)}: this run directory was made for another run ({'; '.join(diffs)}); "
            "use a different --run-dir"
        )


__all__ = ["IDENTITY_KEYS", "check_identity"]
