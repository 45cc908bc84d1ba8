"""`oval report stats`: per dataset and proposer, frames, failed images, accepted / rejected objects, and why
objects fail.

The shape of the paper's appendix table "Training mixture, per dataset". DuckDB reads only the columns it
needs from the committed shards, so this stays interactive at tens of millions of objects.
"""

from __future__ import annotations

from typing import Any

from oval.reports.agreement import fmt
from oval.reports.db import report_connection
from oval.reports.runs import PROPOSALS, PROPOSE, failed_images, table_files
from oval.rundir.layout import ERRORS

TOP_REASONS = 3
REASON_KEY_SQL = "regexp_replace(regexp_replace(lower(reason), '\\b[0-9a-f]{16}\\b', '<id>', 'g'), '[0-9]+', '#', 'g')"
COLUMNS = (
    "dataset",
    "proposer",
    "frames",
    "failed_images",
    "accepted",
    "rejected",
    "skipped",
    "total",
    "objects_per_image",
    "accept_rate",
)


def stats_report(run_dirs: list[str], dataset: str | None = None) -> dict[str, Any]:
    """Per dataset and proposer; `dataset` (a user value) narrows it and is bound as a parameter, never pasted."""
    con = report_connection(*run_dirs)
    files_of = {r: table_files(r, "annotations") for r in run_dirs}
    annotations = [f for r in run_dirs for f in files_of[r]]
    # A run is one proposer and its files share one schema: its first file says which proposer, and whether
    # the annotations carry reason_key (reading every file's footer for these cost 6 s at 40k shards).
    proposers, with_key = {}, set()
    for r in run_dirs:
        first = con.execute("SELECT * FROM read_parquet(?) LIMIT 1", [files_of[r][:1]])
        names = [c[0] for c in first.description]
        row = first.fetchone()
        proposers[r] = row[names.index("proposer")] if row else None
        if "reason_key" in names:
            with_key.add(r)
    # Frames of the shards that have annotations: a partial run's objects per image must not divide by frames
    # whose objects were never counted. Nor by the images that failed (undecodable, or the proposer's call
    # failed): they have no objects, and counted as images they would lower every average without a word.
    con.execute(
        "CREATE TEMP TABLE frame_counts (run INTEGER, dataset VARCHAR, proposer VARCHAR, frames BIGINT, failed BIGINT)"
    )
    for run, run_dir in enumerate(run_dirs):
        frame_files = table_files(run_dir, "frames", with_table="annotations")
        con.execute(
            "INSERT INTO frame_counts SELECT ?, dataset, ?, count(*), 0 FROM read_parquet(?) GROUP BY dataset",
            [run, proposers[run_dir], frame_files],
        )
        failed = failed_images(run_dir)
        datasets = con.execute("SELECT count(*) FROM frame_counts WHERE run = ?", [run]).fetchall()[0][0]
        if failed and datasets == 1:  # an OVAL run is one dataset: the count needs no error file
            con.execute("UPDATE frame_counts SET failed = ? WHERE run = ?", [failed, run])
        elif failed:  # a folder holding several datasets: each failed image's dataset, from its frame
            con.execute(
                """
                UPDATE frame_counts SET failed = x.n
                FROM (SELECT f.dataset, count(DISTINCT e.record_id) AS n
                      FROM read_parquet($errors) e JOIN read_parquet($frames) f ON e.record_id = f.image_id
                      GROUP BY 1) x
                WHERE frame_counts.run = $run AND frame_counts.dataset = x.dataset
                """,
                {
                    "errors": table_files(run_dir, PROPOSALS, f"{ERRORS}/{PROPOSE}", "annotations"),
                    "frames": frame_files,
                    "run": run,
                },
            )
    # Annotations written since reason_key existed carry it (oval.text.reason_key); older files get the same
    # key from SQL, which costs two regular expressions per rejected row (a mix of runs reads NULL for the
    # column where it is missing, and coalesce computes the key). Where every run has the key, the reason
    # column is not read at all: at 10.7 M objects it is ~0.5 GB of text.
    if len(with_key) == len(run_dirs):
        key = "reason_key"
    elif with_key:
        key = "coalesce(reason_key, " + REASON_KEY_SQL + ")"
    else:
        key = REASON_KEY_SQL
    # One scan of the annotations for both the verdict counts and the rejection reasons (each pass over
    # 40k files costs seconds in file opening alone).
    con.execute(
        """
        CREATE TEMP TABLE counted AS
        SELECT dataset, proposer, verdict, reason, count(*) AS n, grouping(verdict) AS by_reason
        FROM (SELECT dataset, proposer, verdict, CASE WHEN verdict = 'reject' THEN {key} END AS reason
              FROM read_parquet($files, union_by_name = true))
        GROUP BY GROUPING SETS ((dataset, proposer, verdict), (dataset, proposer, reason))
        """.replace("{key}", key),
        {"files": annotations},
    )
    rows = con.execute(
        """
        WITH objects AS (
            SELECT dataset, proposer,
                   sum(n) FILTER (WHERE verdict = 'accept') AS accepted,
                   sum(n) FILTER (WHERE verdict = 'reject') AS rejected,
                   sum(n) FILTER (WHERE verdict = 'skip') AS skipped,
                   sum(n) AS total
            FROM counted WHERE by_reason = 0 GROUP BY ALL
        ), frames AS (
            SELECT dataset, proposer, sum(frames) AS frames, sum(failed) AS failed FROM frame_counts
            WHERE $dataset IS NULL OR dataset = $dataset GROUP BY ALL
        )
        SELECT f.dataset, f.proposer, f.frames::BIGINT AS frames, f.failed::BIGINT AS failed_images,
               coalesce(accepted, 0)::BIGINT AS accepted, coalesce(rejected, 0)::BIGINT AS rejected,
               coalesce(skipped, 0)::BIGINT AS skipped, coalesce(total, 0)::BIGINT AS total,
               CASE WHEN f.frames = f.failed THEN NULL
                    ELSE coalesce(total, 0)::DOUBLE / (f.frames - f.failed) END AS objects_per_image,
               CASE WHEN coalesce(total, 0) = 0 THEN NULL ELSE accepted::DOUBLE / total END AS accept_rate
        FROM frames f LEFT JOIN objects o USING (dataset, proposer)
        ORDER BY f.dataset, f.proposer
        """,
        {"dataset": dataset},
    ).fetchall()
    out = [dict(zip(COLUMNS, r, strict=True)) for r in rows]
    # The top reasons of each dataset and proposer by count, ties by text: min_by keeps a heap of TOP_REASONS
    # per group, where a window's row_number sorted every distinct reason (4.7 of 5.2 CPU-s at 3.2 M distinct
    # reasons, as a reasoning judge writes them).
    reasons = con.execute(
        """
        SELECT dataset, proposer, min_by({'reason': reason, 'n': n}, {'k': -n, 'r': reason}, $top)
        FROM counted WHERE by_reason = 1 AND reason IS NOT NULL GROUP BY ALL
        """,
        {"top": TOP_REASONS},
    ).fetchall()
    top = {(d, p): [{"reason": r["reason"], "n": r["n"]} for r in best] for d, p, best in reasons}
    for row in out:
        row["top_rejection_reasons"] = top.get((row["dataset"], row["proposer"]), [])
    return {"runs": run_dirs, "rows": out}


def stats_markdown(report: dict[str, Any]) -> str:
    lines = [
        "# Objects per dataset and proposer",
        "",
        "| " + " | ".join(COLUMNS) + " | top rejection reasons |",
        "|---|---|" + "---:|" * (len(COLUMNS) - 2) + "---|",
    ]
    for row in report["rows"]:
        reasons = "; ".join(f"{r['reason']} ({r['n']})" for r in row["top_rejection_reasons"]).replace("|", "\\|")
        lines.append("| " + " | ".join(fmt(row[c]) for c in COLUMNS) + f" | {reasons} |")
    return "\n".join(lines) + "\n"


__all__ = ["stats_markdown", "stats_report"]
