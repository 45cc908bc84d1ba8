"""The end-of-run summary, computed with DuckDB over the committed shards only."""

from __future__ import annotations

from dataclasses import dataclass, field

import duckdb

from oval.sharding import RunStore, read_marker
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

    @property
    def objects_per_image(self) -> float:
        return self.objects / self.images_labeled if self.images_labeled else 0.0

    @property
    def failed_fraction(self) -> float:
        return self.failed_images / self.images if self.images else 0.0


def committed_files(store: RunStore, table: str, shard_ids: list[int], fingerprint: str) -> list[str]:
    files = []
    for s in shard_ids:
        marker = read_marker(store, table, s)
        if marker and marker["fingerprint"] == fingerprint:
            files.extend(store.path(rel) for rel in marker["files"])
    return files


def summarize(
    store: RunStore, shard_ids: list[int], fingerprints: dict[str, str], wall: float, shards_run: list[int]
) -> RunSummary:
    con = duckdb.connect()
    files = committed_files(store, "annotations", shard_ids, fingerprints["annotations"])
    data = [f for f in files if "/annotations/" in f]
    errors = [f for f in files if "/errors/" in f]
    for s in STAGES[:-1]:
        errors += [
            f
            for f in committed_files(store, s.output_table, shard_ids, fingerprints[s.output_table])
            if "/errors/" in f
        ]
    frame_files = committed_files(store, "frames", shard_ids, fingerprints["frames"])
    images = con.execute("select count(*) from read_parquet(?)", [frame_files]).fetchone()[0] if frame_files else 0
    counts = {"accept": 0, "reject": 0, "skip": 0}
    objects = labeled = 0
    if data:
        for verdict, n in con.execute("select verdict, count(*) from read_parquet(?) group by 1", [data]).fetchall():
            counts[verdict] = n
        objects, labeled = con.execute(
            "select count(*), count(distinct image_id) from read_parquet(?)", [data]
        ).fetchone()
    failed: dict[str, dict[str, int]] = {}
    failed_images = 0
    if errors:
        q = "select stage, error_kind, count(*) from read_parquet(?, union_by_name=true) group by 1, 2 order by 1, 2"
        for stage, kind, n in con.execute(q, [errors]).fetchall():
            failed.setdefault(stage, {})[kind] = n
        failed_images = con.execute(
            "select count(*) from read_parquet(?, union_by_name=true) where stage = 'propose'", [errors]
        ).fetchone()[0]
    seconds = {}
    for s in STAGES:
        total = 0.0
        for shard in shard_ids:
            marker = read_marker(store, s.output_table, shard)
            if marker and marker["fingerprint"] == fingerprints[s.output_table]:
                total += marker["stats"].get("seconds", 0.0)
        seconds[s.name] = round(total, 2)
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
    )


__all__ = ["RunSummary", "committed_files", "summarize"]
