"""The end-of-run summary, computed with DuckDB over the committed shards only."""

from __future__ import annotations

from dataclasses import dataclass, field

import duckdb

from oval.sharding import RunStore, read_failure, read_marker
from oval.stages import STAGES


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
    seconds_per_stage: dict[str, float] = field(default_factory=dict)
    wall_seconds: float = 0.0
    shards: int = 0
    shards_run: int = 0
    shards_incomplete: int = 0  # shards without committed annotations
    failed_shards: list[str] = field(default_factory=list)  # 'stage shard-N: error', one per failed shard
    corrupt_recomputed: int = 0

    @property
    def objects_per_image(self) -> float:
        return self.objects / self.images_labeled if self.images_labeled else 0.0

    @property
    def failed_fraction(self) -> float:
        return self.failed_images / self.images if self.images else 0.0


def committed_markers(store: RunStore, table: str, shard_ids: list[int], fingerprint: str) -> list[dict]:
    """The markers of `table`'s shards committed under `fingerprint` (each read once)."""
    markers = (read_marker(store, table, s) for s in shard_ids)
    return [m for m in markers if m and m["fingerprint"] == fingerprint]


def _files(store: RunStore, markers: list[dict], folder: str) -> list[str]:
    return [store.path(rel) for m in markers for rel in m["files"] if rel.startswith(folder + "/")]


def failed_shards(store: RunStore, shard_ids: list[int], fingerprints: dict[str, str]) -> list[str]:
    """One line per (stage, shard) that failed as a whole under the current config."""
    out = []
    for stage in STAGES:
        for s in shard_ids:
            failure = read_failure(store, stage.output_table, s)
            if failure and failure.get("fingerprint") == fingerprints[stage.output_table]:
                out.append(f"{stage.name} shard-{s:05d}: {failure['error'].splitlines()[0]}")
    return out


def summarize(
    store: RunStore,
    shard_ids: list[int],
    fingerprints: dict[str, str],
    wall: float,
    shards_run: list[int],
    corrupt_recomputed: int = 0,
) -> RunSummary:
    markers = {
        table: committed_markers(store, table, shard_ids, fingerprints[table])
        for table in ("frames", *(s.output_table for s in STAGES))
    }
    images = sum(m["stats"]["rows"] for m in markers["frames"])
    data = _files(store, markers["annotations"], "annotations")
    errors = [f for s in STAGES for f in _files(store, markers[s.output_table], "errors")]
    con = duckdb.connect()
    counts = {"accept": 0, "reject": 0, "skip": 0}
    objects = labeled = 0
    if data:
        for verdict, n in con.execute("select verdict, count(*) from read_parquet(?) group by 1", [data]).fetchall():
            counts[verdict] = n
        objects, labeled = con.execute(
            "select count(*), count(distinct image_id) from read_parquet(?)", [data]
        ).fetchone()
    failed: dict[str, dict[str, int]] = {}
    if errors:
        q = "select stage, error_kind, count(*) from read_parquet(?, union_by_name=true) group by 1, 2 order by 1, 2"
        for stage, kind, n in con.execute(q, [errors]).fetchall():
            failed.setdefault(stage, {})[kind] = n
    # Every propose error is one image: it failed to decode or its proposer call failed.
    failed_images = sum(failed.get("propose", {}).values())
    seconds = {s.name: round(sum(m["stats"].get("seconds", 0.0) for m in markers[s.output_table]), 2) for s in STAGES}
    return RunSummary(
        run_dir=store.root,
        images=images,
        images_labeled=labeled,
        objects=objects,
        accept=counts["accept"],
        reject=counts["reject"],
        skip=counts["skip"],
        failed_images=failed_images,
        failed_records=failed,
        seconds_per_stage=seconds,
        wall_seconds=round(wall, 2),
        shards=len(shard_ids),
        shards_run=len(shards_run),
        shards_incomplete=len(shard_ids) - len(markers["annotations"]),
        failed_shards=failed_shards(store, shard_ids, fingerprints),
        corrupt_recomputed=corrupt_recomputed,
    )


__all__ = ["RunSummary", "committed_markers", "failed_shards", "summarize"]
