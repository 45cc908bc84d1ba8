"""The SQL metrics against scikit-learn, on random label pairs and on every edge case."""

import math
import warnings

import duckdb
import numpy as np
import pyarrow as pa
import pytest
from sklearn.metrics import balanced_accuracy_score, cohen_kappa_score, matthews_corrcoef

from oval.reports.metrics import agreement


def _sql(good: list[bool], verdict: list[str]) -> dict:
    con = duckdb.connect()
    con.register("t", pa.table({"good": pa.array(good, pa.bool_()), "verdict": pa.array(verdict, pa.string())}))
    (row,) = agreement(con, "t")
    return row


def _sklearn(good: list[bool], verdict: list[str]) -> dict:
    pairs = [(int(g), int(v == "accept")) for g, v in zip(good, verdict, strict=True) if v != "skip"]
    t, p = [a for a, _ in pairs], [b for _, b in pairs]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kappa = cohen_kappa_score(t, p)
        return {
            "kappa": None if math.isnan(kappa) else kappa,
            "mcc": matthews_corrcoef(t, p),
            "balanced_accuracy": balanced_accuracy_score(t, p),
            "agreement": float(np.mean(np.array(t) == np.array(p))),
        }


def _check(good, verdict):
    ours, ref = _sql(good, verdict), _sklearn(good, verdict)
    for key, value in ref.items():
        if value is None:
            assert ours[key] is None, key
        else:
            assert ours[key] == pytest.approx(value, abs=1e-12), (key, good, verdict)


def test_matches_sklearn_on_random_label_pairs():
    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(1, 60))
        good = (rng.random(n) < rng.random()).tolist()
        verdict = rng.choice(["accept", "reject", "skip"], n, p=[0.5, 0.4, 0.1]).tolist()
        if all(v == "skip" for v in verdict):
            verdict[0] = "accept"
        _check(good, verdict)


def test_the_reference_fixtures():
    # reliability.md: t = [0,1,0,0,1,0], p = [0,1,0,0,0,1] gives kappa = MCC = 0.25, BA = 0.625.
    good = [False, True, False, False, True, False]
    verdict = ["reject", "accept", "reject", "reject", "reject", "accept"]
    row = _sql(good, verdict)
    assert row["kappa"] == pytest.approx(0.25) and row["mcc"] == pytest.approx(0.25)
    assert row["balanced_accuracy"] == pytest.approx(0.625)


@pytest.mark.parametrize(
    ("good", "verdict"),
    [
        ([True, True, True], ["accept", "accept", "accept"]),  # both constant, same class: kappa undefined
        ([False, False], ["reject", "reject"]),
        ([True, True, True, True], ["accept", "reject", "accept", "reject"]),  # humans constant
        ([True, False, True, False], ["accept", "accept", "accept", "accept"]),  # judge constant
        ([True, True], ["reject", "reject"]),  # constant, opposite classes
        ([True], ["accept"]),
    ],
)
def test_edge_cases_follow_sklearn(good, verdict):
    _check(good, verdict)


def test_constant_raters_conventions_are_explicit():
    row = _sql([True, True, True], ["accept", "accept", "accept"])
    assert row["kappa"] is None and row["mcc"] == 0.0 and row["balanced_accuracy"] == 1.0
    assert row["recall_bad"] is None and row["recall_good"] == 1.0 and row["precision_kept"] == 1.0


def test_abstentions_are_coverage_not_a_third_class_and_empty_input_is_all_null():
    row = _sql([True, False, True, False], ["accept", "reject", "skip", "skip"])
    assert row["n"] == 2 and row["coverage"] == 0.5 and row["agreement"] == 1.0 and row["label_accuracy"] == 0.5
    empty = _sql([], [])
    assert empty["n"] == 0 and all(empty[k] is None for k in empty if k != "n")
    unjudged = _sql([True], ["skip"])
    assert unjudged["n"] == 0 and unjudged["agreement"] is None and unjudged["coverage"] == 0.0


def test_per_group_metrics_and_precision_of_kept_objects():
    con = duckdb.connect()
    table = pa.table(
        {
            "proposer": ["sparse"] * 4 + ["dense"] * 4,
            "good": [True, True, False, False, True, False, False, False],
            "verdict": ["accept", "accept", "accept", "reject", "accept", "accept", "reject", "reject"],
        }
    )
    con.register("t", table)
    rows = {r["proposer"]: r for r in agreement(con, "t", ("proposer",))}
    assert rows["sparse"]["precision_kept"] == pytest.approx(2 / 3) and rows["sparse"]["recall_bad"] == 0.5
    assert rows["dense"]["label_accuracy"] == 0.25 and rows["dense"]["recall_good"] == 1.0
