"""Bootstrap intervals over images: the formulas match the SQL metrics, and the intervals cover the truth."""

import duckdb
import numpy as np
import pyarrow as pa
import pytest

from oval.reports.bootstrap import INTERVAL_METRICS, intervals, metric_values, paired_difference
from oval.reports.metrics import agreement


def _rows(counts: list[tuple[int, int, int, int, int]]) -> pa.Table:
    """Judged objects from (tp, fp, tn, fn, skipped) per image."""
    good, verdict, image = [], [], []
    for k, (tp, fp, tn, fn, skip) in enumerate(counts):
        for g, v, n in (
            (True, "accept", tp),
            (False, "accept", fp),
            (False, "reject", tn),
            (True, "reject", fn),
            (True, "skip", skip),
        ):
            good += [g] * n
            verdict += [v] * n
            image += [f"img{k}"] * n
    return pa.table({"good": good, "verdict": verdict, "image_id": image})


@pytest.mark.parametrize(
    "counts",
    [
        [(5, 2, 7, 1, 0), (0, 3, 2, 4, 2)],
        [(4, 0, 0, 0, 0)],  # one class only: kappa undefined, MCC 0, balanced accuracy = that recall
        [(0, 0, 3, 2, 1)],
        [(3, 3, 0, 0, 0)],  # the judge accepts everything
        [(0, 0, 0, 0, 5)],  # only abstentions
    ],
)
def test_the_vectorised_metrics_equal_the_sql_metrics(counts):
    con = duckdb.connect()
    con.register("judged", _rows(counts))
    (sql,) = agreement(con, "judged")
    tp, fp, tn, fn, skip = np.sum(counts, axis=0)
    totals = np.array([tp, fp, tn, fn, tp + fp + tn + fn + skip, tp + fn + skip])
    values = metric_values(totals)
    for name in INTERVAL_METRICS:
        want, got = sql[name], float(values[name])
        assert (want is None and np.isnan(got)) or got == pytest.approx(want), name


def _golden_set(rng: np.random.Generator, images: int = 100, objects: int = 40) -> dict[str, list[int]]:
    """A judge whose accuracy varies from image to image (Beta(3, 1): mean 0.75), humans 60% 'good'."""
    by_image = {}
    for k in range(images):
        accuracy = rng.beta(3.0, 1.0)
        good = rng.random(objects) < 0.6
        right = rng.random(objects) < accuracy
        accept = np.where(right, good, ~good)
        tp, fp = int((accept & good).sum()), int((accept & ~good).sum())
        tn, fn = int((~accept & ~good).sum()), int((~accept & good).sum())
        by_image[f"img{k:03d}"] = [tp, fp, tn, fn, objects, int(good.sum())]
    return by_image


def test_image_bootstrap_intervals_cover_the_true_agreement():
    # True agreement: the mean per-image accuracy, 0.75. Objects on one image share its accuracy, so an
    # object-level bootstrap would be too narrow; the image bootstrap must cover about 95% of the time.
    rng = np.random.default_rng(7)
    trials, covered, widths = 300, 0, []
    for t in range(trials):
        ci = intervals(_golden_set(rng), resamples=500, seed=t)["agreement"]
        covered += ci[0] <= 0.75 <= ci[1]
        widths.append(ci[1] - ci[0])
    assert 0.90 <= covered / trials <= 0.985, covered / trials
    # The same data resampled by object instead: clearly narrower, so it would under-cover.
    sample = _golden_set(np.random.default_rng(1))
    per_object = np.array([[tp + tn, fp + fn] for tp, fp, tn, fn, _, _ in sample.values()]).sum(axis=0)
    p = per_object[0] / per_object.sum()
    naive_width = 2 * 1.96 * np.sqrt(p * (1 - p) / per_object.sum())
    assert naive_width < 0.6 * np.mean(widths)


def test_a_paired_difference_is_significant_only_when_it_is_real():
    rng = np.random.default_rng(3)
    base = _golden_set(rng)
    same = {k: list(v) for k, v in base.items()}
    result = paired_difference(base, same)
    assert result["agreement"]["difference"] == 0.0 and not result["agreement"]["significant"]
    # A judge that turns 3 of each image's wrong rejections into right acceptances is better, clearly.
    better = {k: [tp + min(3, fn), fp, tn, fn - min(3, fn), n, g] for k, (tp, fp, tn, fn, n, g) in base.items()}
    result = paired_difference(base, better)
    assert result["agreement"]["difference"] > 0 and result["agreement"]["significant"]
    assert result["recall_good"]["ci"][0] > 0
    # Two independent noisy judges of the same quality: usually not significant.
    flips = sum(paired_difference(_golden_set(rng), _golden_set(rng))["agreement"]["significant"] for _ in range(40))
    assert flips <= 6
