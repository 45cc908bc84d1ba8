"""Agreement of the judge with human labels, in SQL, following scikit-learn's conventions exactly.

Input: a relation with a boolean `good` (the human said the object is correct) and a `verdict`
('accept', 'reject' or 'skip'). A judge's 'skip' is an abstention: it is left out of the agreement metrics
(sklearn would silently treat it as a third class) and reported as `coverage` instead.

Edge cases, each matching sklearn 1.9 (`cohen_kappa_score`, `matthews_corrcoef`, `balanced_accuracy_score`):
- no judged objects: every metric is NULL (sklearn raises on empty input);
- kappa when both raters are constant on the same class (1 - p_e = 0): NULL (sklearn returns nan);
- MCC with a zero denominator (either rater constant): 0.0;
- balanced accuracy averages recall over the classes present among the humans' labels only, so with one
  class it is that class's recall; recall_good / recall_bad / precision_kept are NULL without support.
Every division is guarded with CASE, because DuckDB's IEEE float division returns inf or nan, not NULL.
"""

from __future__ import annotations

from typing import Any

import duckdb

METRICS = (
    "n",
    "agreement",
    "kappa",
    "mcc",
    "balanced_accuracy",
    "recall_bad",
    "recall_good",
    "precision_kept",
    "label_accuracy",
    "coverage",
)


def _div(num: str, den: str) -> str:
    return f"CASE WHEN ({den}) = 0 THEN NULL ELSE ({num})::DOUBLE / ({den}) END"


def metrics_sql(source: str, groups: tuple[str, ...] = ()) -> str:
    """SQL computing `METRICS` per group over `source` (a table name or subquery with `good` and `verdict`).

    `groups` are column names of `source`, checked by the caller against the known columns (identifiers cannot
    be bound as parameters).
    """
    keys = ", ".join(groups)
    select_keys = f"{keys}, " if groups else ""
    group_by = f"GROUP BY {keys}" if groups else ""
    counts = f"""
        SELECT {select_keys}
            count(*) AS n_all,
            count(*) FILTER (WHERE good) AS good_all,
            count(*) FILTER (WHERE verdict = 'accept' AND good) AS tp,
            count(*) FILTER (WHERE verdict = 'accept' AND NOT good) AS fp,
            count(*) FILTER (WHERE verdict = 'reject' AND NOT good) AS tn,
            count(*) FILTER (WHERE verdict = 'reject' AND good) AS fn
        FROM {source}
        WHERE good IS NOT NULL
        {group_by}
    """
    # Integer arithmetic (HUGEINT) until the last division, so "1 - p_e = 0" is tested exactly.
    n = "(tp + fp + tn + fn)::HUGEINT"
    chance = "((tp + fp) * (tp + fn) + (tn + fn) * (tn + fp))::HUGEINT"
    mcc_den = "((tp + fp) * (tp + fn))::DOUBLE * ((tn + fp) * (tn + fn))::DOUBLE"
    recall_good = _div("tp", "tp + fn")
    recall_bad = _div("tn", "tn + fp")
    return f"""
        SELECT {select_keys}
            ({n})::BIGINT AS n,
            {_div("tp + tn", n)} AS agreement,
            CASE WHEN {n} = 0 OR {n} * {n} - {chance} = 0 THEN NULL
                 ELSE ({n} * (tp + tn) - {chance})::DOUBLE / ({n} * {n} - {chance})::DOUBLE END AS kappa,
            CASE WHEN {n} = 0 THEN NULL WHEN {mcc_den} = 0 THEN 0.0
                 ELSE ((tp * tn)::DOUBLE - (fp * fn)::DOUBLE) / sqrt({mcc_den}) END AS mcc,
            CASE WHEN tp + fn > 0 AND tn + fp > 0 THEN (({recall_good}) + ({recall_bad})) / 2
                 WHEN tp + fn > 0 THEN {recall_good}
                 WHEN tn + fp > 0 THEN {recall_bad}
                 ELSE NULL END AS balanced_accuracy,
            {recall_bad} AS recall_bad,
            {recall_good} AS recall_good,
            {_div("tp", "tp + fp")} AS precision_kept,
            {_div("good_all", "n_all")} AS label_accuracy,
            {_div(n, "n_all")} AS coverage
        FROM ({counts}) AS counts
        {"ORDER BY " + keys if groups else ""}
    """


def agreement(
    con: duckdb.DuckDBPyConnection, source: str, groups: tuple[str, ...] = (), params: list[Any] | None = None
) -> list[dict[str, Any]]:
    """`metrics_sql` run on `con`, as one dict per group (NULL becomes None)."""
    cursor = con.execute(metrics_sql(source, groups), params or [])
    names = [d[0] for d in cursor.description]
    return [dict(zip(names, row, strict=True)) for row in cursor.fetchall()]


__all__ = ["METRICS", "agreement", "metrics_sql"]
