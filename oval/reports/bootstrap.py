"""Confidence intervals for the agreement metrics, by a bootstrap that resamples images.

Objects of one image are not independent (one scene, one judge mood, one annotator), so resampling objects
would understate the uncertainty. A golden set is a sample of images: each resample draws as many images as
the set has, with replacement, and recomputes every metric from the drawn images' confusion counts. The
interval is the 2.5th-97.5th percentile of the resampled values (RESAMPLES draws, seeded by SEED).

A difference between two judges on the same golden set is tested the same way, paired: both are
recomputed on the same drawn images, and the difference is significant when its 95% interval excludes 0.

The metric formulas here are the vectorised twins of `metrics.py`'s SQL (a test holds them equal).
"""

from __future__ import annotations

from typing import Any

import duckdb
import numpy as np

from oval.reports.metrics import METRICS

RESAMPLES = 1000
SEED = 0
LEVEL = 0.95
COUNTS = ("tp", "fp", "tn", "fn", "n_all", "good_all")
INTERVAL_METRICS = tuple(m for m in METRICS if m != "n")  # a count has no interval


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den == 0, np.nan, num / np.where(den == 0, 1, den))


def metric_values(totals: np.ndarray) -> dict[str, np.ndarray]:
    """Every interval metric from confusion totals (..., 6) in COUNTS order; NaN where undefined."""
    tp, fp, tn, fn, n_all, good_all = (totals[..., k].astype(np.float64) for k in range(6))
    n = tp + fp + tn + fn
    chance = (tp + fp) * (tp + fn) + (tn + fn) * (tn + fp)
    mcc_den = (tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)
    recall_good, recall_bad = _ratio(tp, tp + fn), _ratio(tn, tn + fp)
    with np.errstate(divide="ignore", invalid="ignore"):
        mcc = np.where(mcc_den == 0, 0.0, (tp * tn - fp * fn) / np.sqrt(np.where(mcc_den == 0, 1, mcc_den)))
    balanced = np.where(
        (tp + fn > 0) & (tn + fp > 0),
        (recall_good + recall_bad) / 2,
        np.where(tp + fn > 0, recall_good, recall_bad),
    )
    return {
        "agreement": _ratio(tp + tn, n),
        "kappa": np.where(n == 0, np.nan, _ratio(n * (tp + tn) - chance, n * n - chance)),
        "mcc": np.where(n == 0, np.nan, mcc),
        "balanced_accuracy": balanced,
        "recall_bad": recall_bad,
        "recall_good": recall_good,
        "precision_kept": _ratio(tp, tp + fp),
        "label_accuracy": _ratio(good_all, n_all),
        "coverage": _ratio(n, n_all),
    }


def counts_by_image(
    con: duckdb.DuckDBPyConnection, source: str, group: str | None = None
) -> dict[Any, dict[str, list[int]]]:
    """{group value (None without a group): {image_id: confusion counts in COUNTS order}}.

    `source` has `good`, `verdict`, `image_id` and the `group` column (a name the caller checked)."""
    key = f"{group}, " if group else "NULL, "
    cursor = con.execute(
        f"""SELECT {key}image_id,
            count(*) FILTER (WHERE verdict = 'accept' AND good),
            count(*) FILTER (WHERE verdict = 'accept' AND NOT good),
            count(*) FILTER (WHERE verdict = 'reject' AND NOT good),
            count(*) FILTER (WHERE verdict = 'reject' AND good),
            count(*),
            count(*) FILTER (WHERE good)
        FROM {source} WHERE good IS NOT NULL GROUP BY ALL ORDER BY ALL"""
    )
    out: dict[Any, dict[str, list[int]]] = {}
    for g, image, *counts in cursor.fetchall():
        out.setdefault(g, {})[image] = counts
    return out


def _weights(images: int, resamples: int, seed: int) -> np.ndarray:
    """How often each image is drawn in each resample: (resamples, images), rows summing to `images`."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(images, np.full(images, 1.0 / images), size=resamples)


def _percentiles(values: np.ndarray) -> list[float] | None:
    defined = values[~np.isnan(values)]
    if defined.size < values.size / 2:  # undefined in most resamples: no honest interval
        return None
    tail = 100 * (1 - LEVEL) / 2
    lo, hi = np.percentile(defined, [tail, 100 - tail])
    return [float(lo), float(hi)]


def intervals(
    by_image: dict[str, list[int]], resamples: int = RESAMPLES, seed: int = SEED
) -> dict[str, list[float] | None]:
    """95% bootstrap interval of every interval metric, from each image's confusion counts."""
    if not by_image:
        return dict.fromkeys(INTERVAL_METRICS)
    counts = np.array([by_image[i] for i in sorted(by_image)], np.int64)
    totals = _weights(len(counts), resamples, seed) @ counts
    return {name: _percentiles(v) for name, v in metric_values(totals).items()}


def paired_difference(
    base: dict[str, list[int]], other: dict[str, list[int]], resamples: int = RESAMPLES, seed: int = SEED
) -> dict[str, dict[str, Any]]:
    """other - base per metric, on the images both judged: the point difference, its paired 95% bootstrap
    interval, and whether that interval excludes 0."""
    images = sorted(set(base) & set(other))
    if not images:
        return {}
    a = np.array([base[i] for i in images], np.int64)
    b = np.array([other[i] for i in images], np.int64)
    w = _weights(len(images), resamples, seed)
    point_a, point_b = metric_values(a.sum(axis=0)), metric_values(b.sum(axis=0))
    boot_a, boot_b = metric_values(w @ a), metric_values(w @ b)
    out = {}
    for name in INTERVAL_METRICS:
        diff = float(point_b[name] - point_a[name])
        ci = _percentiles(boot_b[name] - boot_a[name])
        out[name] = {
            "difference": None if np.isnan(diff) else diff,
            "ci": ci,
            "significant": bool(ci is not None and (ci[0] > 0 or ci[1] < 0)),
        }
    return out


__all__ = [
    "INTERVAL_METRICS",
    "RESAMPLES",
    "SEED",
    "counts_by_image",
    "intervals",
    "metric_values",
    "paired_difference",
]
