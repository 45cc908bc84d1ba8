"""Run directories of an earlier layout kept their markers beside the shards (`annotations/_shard-N.done.json`),
which made `polars.read_parquet('R/annotations/')` and Hugging Face `datasets` fail on the JSON files.

`label`/`resume` (the writers, under the lock) move them to `R/_commits/<table>/`; every reader refuses an
old-layout directory with a message saying to run `oval resume R` once, instead of reading it half-right.
"""

from __future__ import annotations

from oval.rundir.fence import RunConflict
from oval.rundir.layout import COMMITS, STRAYS, failure_file, legacy_marker, marker_file
from oval.rundir.store import RunStore


def legacy_markers(store: RunStore) -> list[tuple[str, str]]:
    """(old path, new path) of every marker and failure record in the old layout."""
    moves = []
    for folder in store.list_dir(""):
        if folder.startswith((".", COMMITS, STRAYS)) or store.info(folder).type.name != "Directory":
            continue
        for name in store.list_dir(folder):
            found = legacy_marker(name)
            if found:
                shard_id, kind = found
                new = marker_file(folder, shard_id) if kind == "done" else failure_file(folder, shard_id)
                moves.append((f"{folder}/{name}", new))
    return moves


def migrate(store: RunStore) -> int:
    """Move old-layout markers to `_commits/`; returns how many moved. Only a writer holding the lock calls it."""
    moves = legacy_markers(store)
    for old, new in moves:
        store.move(old, new)
    return len(moves)


def refuse_legacy(store: RunStore, how: str = "oval resume") -> None:
    moves = legacy_markers(store)
    if moves:
        raise RunConflict(
            f"{store.root}: this run directory uses OVAL's old layout ({len(moves)} markers beside the shards, "
            f"e.g. {moves[0][0]}); run `{how} {store.root}` once to move them to {COMMITS}/"
        )


__all__ = ["legacy_markers", "migrate", "refuse_legacy"]
