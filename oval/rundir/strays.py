"""Files in a table folder that no marker names: an interrupted commit's output, or something a person left.

Either way a `*.parquet` glob over the folder would read them next to the committed rows (twice, for a
copied shard). `oval status` lists them; `label`/`resume` delete the uncommitted outputs of interrupted
commits (they carry OVAL's own shard names and are about to be rewritten) and move anything else aside to
`R/_strays/`, saying so, so that no data a person put there is deleted.
"""

from __future__ import annotations

from collections.abc import Iterable

from oval.rundir.layout import STRAYS, file_shard
from oval.rundir.marker import Marker
from oval.rundir.store import RunStore


def unnamed_files(store: RunStore, folders: Iterable[str], markers: Iterable[Marker]) -> list[str]:
    """Relative paths of the files under `folders` that none of `markers` names (temp files excepted)."""
    named = {rel for m in markers for rel in m.files}
    out = []
    for folder in folders:
        for info in store.list_files(folder, recursive=True):
            rel = store.rel(info.path)
            if not info.base_name.startswith(".") and rel not in named:
                out.append(rel)
    return sorted(out)


def set_aside(store: RunStore, rels: Iterable[str]) -> list[str]:
    """Delete uncommitted shard outputs, move other unnamed files to `_strays/`; returns the moves, as text."""
    moved = []
    for rel in rels:
        if file_shard(rel.rsplit("/", 1)[-1]) is not None and rel.count("/") <= 2:
            store.remove(rel)  # an interrupted commit's file: no marker vouches for it, it is recomputed
            continue
        dest = f"{STRAYS}/{rel}"
        store.move(rel, dest)
        moved.append(f"{rel} -> {dest}")
    return moved


__all__ = ["set_aside", "unnamed_files"]
