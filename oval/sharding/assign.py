"""Which shard each frame belongs to, stable as a dataset grows."""

from __future__ import annotations

from oval.sharding.split import split_frames


def assign_shards(ids: list[str], existing: dict[int, list[str]], shard_size: int) -> list[list[int]]:
    """Positions in `ids` per shard, stable under growth: a frame already in a shard stays there, new frames
    fill new shards after the last one, so adding frames (or a scene that sorts first) never reshuffles done
    work."""
    where = {iid: s for s, shard_ids in existing.items() for iid in shard_ids}
    count = max(existing, default=-1) + 1
    shards: list[list[int]] = [[] for _ in range(count)]
    new = []
    for position, iid in enumerate(ids):
        s = where.get(iid)
        if s is None:
            new.append(position)
        else:
            shards[s].append(position)
    if count and not any(shards):  # nothing of the old listing is left: start over
        shards, count = [], 0
    shards += split_frames(new, shard_size)
    return shards


__all__ = ["assign_shards"]
