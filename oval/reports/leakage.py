"""`oval report leakage`: proof that no excluded (evaluation) scene reached any table of a run.

Every committed table is checked: a row leaks if its image belongs to an excluded scene, judged by the
frame's `scene` and by every folder of its image path (so a reader that left `scene` empty is still caught).
Tables keyed by object id are traced to their image through `proposals`.
"""

from __future__ import annotations

from typing import Any

import pyarrow as pa

from oval.datasets.exclusions import exclusion_patterns
from oval.reports.db import report_connection
from oval.reports.runs import ReportError, run_meta, table_files

BY_IMAGE = ("frames", "proposals", "objects", "annotations")
BY_OBJECT = ("descriptions", "judgments", "pools")


def leakage_report(run_dir: str, files: list[str], defaults: bool = True) -> dict[str, Any]:
    config = run_meta(run_dir).get("config", {})
    if not config:
        raise ReportError(f"{run_dir}/run.json: missing; leakage needs the run's dataset and root")
    sources = exclusion_patterns(config["dataset"], config["root"], files, defaults)
    patterns = sorted({p for ps in sources.values() for p in ps})
    if not patterns:
        raise ReportError(f"no exclusion patterns for {config['dataset']!r}: pass --exclude FILE")
    con = report_connection(run_dir)
    con.register("patterns", pa.table({"pattern": patterns}))
    con.execute(
        "CREATE TEMP TABLE frames_all AS "
        "SELECT image_id, scene, image_path FROM read_parquet(?, union_by_name = true)",
        [table_files(run_dir, "frames")],
    )
    con.execute(
        """CREATE TEMP TABLE leaked_images AS
        SELECT DISTINCT f.image_id, coalesce(f.scene, '') AS scene, f.image_path FROM frames_all f, patterns p
        WHERE f.scene GLOB p.pattern
           OR len([c FOR c IN string_split(f.image_path, '/') IF c GLOB p.pattern]) > 0"""
    )
    con.execute(
        "CREATE TEMP TABLE object_images AS SELECT object_id, image_id FROM read_parquet(?)",
        [table_files(run_dir, "proposals")],
    )
    tables: dict[str, dict[str, int]] = {}
    for table in BY_IMAGE + BY_OBJECT + ("errors",):
        try:
            paths = table_files(run_dir, table) if table != "errors" else _error_files(run_dir)
        except ReportError:
            continue
        if not paths:
            continue
        if table in BY_IMAGE:
            key = "t.image_id"
            source = "read_parquet(?, union_by_name = true) t"
        elif table in BY_OBJECT:
            key = "o.image_id"
            source = "read_parquet(?, union_by_name = true) t JOIN object_images o USING (object_id)"
        else:
            key = "coalesce(o.image_id, t.record_id)"
            source = "read_parquet(?, union_by_name = true) t LEFT JOIN object_images o ON o.object_id = t.record_id"
        rows, leaked = con.execute(
            f"SELECT count(*), count(*) FILTER (WHERE {key} IN (SELECT image_id FROM leaked_images)) FROM {source}",
            [paths],
        ).fetchone()
        tables[table] = {"rows": int(rows), "leaked": int(leaked)}
    examples = con.execute("SELECT scene, image_path FROM leaked_images ORDER BY image_path LIMIT 10").fetchall()
    return {
        "run": run_dir,
        "dataset": config["dataset"],
        "sources": {k: len(v) for k, v in sources.items()},
        "patterns": len(patterns),
        "tables": tables,
        "leaked_rows": sum(t["leaked"] for t in tables.values()),
        "examples": [{"scene": s, "image_path": p} for s, p in examples],
    }


def _error_files(run_dir: str) -> list[str]:
    from oval.stages import STAGES

    out = []
    for stage in STAGES:
        try:
            out += table_files(run_dir, stage.output_table, f"errors/{stage.name}")
        except ReportError:
            continue
    return out


__all__ = ["leakage_report"]
