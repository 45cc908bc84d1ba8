"""Where workers say what they committed, so the driver's live progress costs O(new events).

Re-listing every table's markers each poll costs O(shards) per poll (243,750 markers at 40,625 shards × 6
tables). Instead each worker, right after a shard's commit, posts the marker's stats here (a Ray actor,
made in execute.py), and the driver reads only the events since its last poll. The listing is still the
truth: the driver lists once before the run and once after it, so a lost event (a worker killed between
its commit and its post) only delays a bar until the end.
"""

from __future__ import annotations

from typing import Any


class ProgressBoard:
    def __init__(self) -> None:
        self.events: list[tuple[str, int, dict[str, Any]]] = []

    def committed(self, table: str, shard_id: int, stats: dict[str, Any]) -> None:
        self.events.append((table, shard_id, stats))

    def since(self, cursor: int) -> tuple[list[tuple[str, int, dict[str, Any]]], int]:
        """The events after `cursor`, and the cursor to ask from next time."""
        return self.events[cursor:], len(self.events)


__all__ = ["ProgressBoard"]
