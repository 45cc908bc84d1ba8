"""`oval mix stats`: the realised recipe of a mixture beside the configured one, and its invariants.

Streams the committed example shards (only the columns it needs), so it runs in constant memory. Each
proportion is checked against its configured value within three standard errors of a binomial share.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import pyarrow.parquet as pq

from oval.mixtures.shard import EXAMPLES
from oval.rundir import Markers, RunStore, data_file, refuse_legacy

COLUMNS = ["task", "subtask", "q", "forced", "drawn", "context", "target"]
INSERTED = ("duplicate", "hallucination")


def example_files(out: str, manifest: dict[str, Any]) -> list[str]:
    """The example files of the mixture's shards committed under the manifest's (the recipe's) fingerprint."""
    fingerprint, shards = manifest["fingerprint"], manifest["shards"]
    store = RunStore.open(out, create=False)
    refuse_legacy(store, "oval mix RUNS --out")
    markers = Markers(store)
    return [store.path(data_file(EXAMPLES, s)) for s in range(shards) if markers.current(EXAMPLES, s, fingerprint)]


def _share(k: int, n: int) -> float | None:
    return k / n if n else None


def _check(realised: float | None, expected: float, n: int) -> str:
    if realised is None:
        return "n/a"
    se = math.sqrt(max(expected * (1 - expected), 1e-12) / max(n, 1))
    return "ok" if abs(realised - expected) <= 3 * se + 1e-9 else "OFF"


def _spatial(context: list[dict[str, Any]]) -> bool:
    keys = [(e["y"], e["x"], e["label"]) for e in context]
    return keys == sorted(keys)


def mixture_stats(out: str, manifest: dict[str, Any]) -> dict[str, Any]:
    cfg = manifest["recipe"]
    files = example_files(out, manifest)
    tasks: Counter[str] = Counter()
    subtasks: Counter[tuple[str, str]] = Counter()
    qs: list[float] = []
    forced = clean = corrupted = drawn = 0
    expected_draws = variance = 0.0
    expected_corrupted = corrupted_variance = 0.0
    displacement: dict[str, list[float]] = {"none": [], "position": [], "far": []}
    violations = Counter()
    fs = RunStore.open(out, create=False).fs
    for path in files:
        with fs.open_input_file(path) as handle:
            batches = list(pq.ParquetFile(handle).iter_batches(columns=COLUMNS, batch_size=2048))
        for batch in batches:
            for ex in batch.to_pylist():
                tasks[ex["task"]] += 1
                subtasks[(ex["task"], ex["subtask"])] += 1
                context, target = ex["context"], ex["target"]
                if cfg["order"] == "spatial" and not _spatial(context):
                    violations["context not in spatial order"] += 1
                if ex["task"] == "add":
                    shown = {(e["label"], e["x"], e["y"]) for e in context}
                    if any((t["label"], t["x"], t["y"]) in shown for t in target):
                        violations["ADD target repeats a context object"] += 1
                    continue
                if ex["subtask"] == "noop":
                    if target:
                        violations["no-op with a non-empty target"] += 1
                    if any(e["corruption"] != "none" for e in context):
                        violations["no-op with a corrupted entry"] += 1
                else:
                    qs.append(ex["q"])
                    forced += bool(ex["forced"])
                    objects = sum(e["corruption"] not in INSERTED for e in context)
                    clean += objects
                    corrupted += sum(e["corruption"] != "none" for e in context)
                    drawn += ex["drawn"]
                    expected_draws += ex["q"] * objects
                    variance += ex["q"] * (1 - ex["q"]) * objects
                    # With forcing, an example whose draws hit nothing gets one corruption anyway.
                    none = (1 - ex["q"]) ** objects if cfg.get("force_corruption", True) else 0.0
                    expected_corrupted += ex["q"] * objects + none
                    corrupted_variance += ex["q"] * (1 - ex["q"]) * objects + none * (1 - none)
                for e in context:
                    if e["corruption"] in displacement:
                        displacement[e["corruption"]].append(e["displacement"])
    n = sum(tasks.values())
    n_add, n_er = tasks["add"], tasks["edit_remove"]
    partial = subtasks[("add", "crop")] + subtasks[("add", "subsample")]
    rows = [
        ("ADD share of examples", cfg["add_share"], _share(n_add, n), n),
        ("partial-map share of ADD", cfg["add_partial_share"], _share(partial, n_add), n_add),
        ("crop share of partial ADD", cfg["partial_crop_share"], _share(subtasks[("add", "crop")], partial), partial),
        ("no-op share of EDIT-REMOVE", cfg["noop_share"], _share(subtasks[("edit_remove", "noop")], n_er), n_er),
    ]
    non_noop = n_er - subtasks[("edit_remove", "noop")]
    for sub in ("edit", "remove", "mixed"):
        rows.append(
            (
                f"{sub} share of corrupted EDIT-REMOVE",
                1 / 3,
                _share(subtasks[("edit_remove", sub)], non_noop),
                non_noop,
            )
        )
    if cfg["add_only"]:
        rows[0] = ("ADD share of examples", 1.0, _share(n_add, n), n)
    checks = [{"quantity": q, "configured": c, "realised": r, "n": k, "check": _check(r, c, k)} for q, c, r, k in rows]
    q_mean = sum(qs) / len(qs) if qs else None
    expected_q = (cfg["q_min"] + cfg["q_max"]) / 2
    ranges = {k: [min(v), max(v)] if v else None for k, v in displacement.items()}
    jitter_max, edit_lo, edit_hi, far_lo = (
        (ranges["none"] or [0, 0])[1],
        (ranges["position"] or [math.inf, 0])[0],
        (ranges["position"] or [0, 0])[1],
        (ranges["far"] or [math.inf, 0])[0],
    )
    return {
        "examples": n,
        "tasks": dict(tasks),
        "subtasks": {f"{t}/{s}": k for (t, s), k in sorted(subtasks.items())},
        "proportions": checks,
        "q": {
            "configured": [cfg["q_min"], cfg["q_max"]],
            "mean": q_mean,
            "expected_mean": expected_q,
            "min": min(qs) if qs else None,
            "max": max(qs) if qs else None,
            "n": len(qs),
        },
        # Each object draws its corruption with the example's q: the draws must match sum(q * objects).
        "per_object_draw_rate": _share(drawn, clean),
        "expected_draw_rate": _share(expected_draws, clean) if clean else None,
        "draw_rate_check": (
            "n/a" if not clean else ("ok" if abs(drawn - expected_draws) <= 3 * math.sqrt(variance) + 1e-9 else "OFF")
        ),
        "per_object_corruption_rate": _share(corrupted, clean),
        # What the rule implies after forcing: n*q + (1-q)^n corruptions per example of n objects.
        "expected_corruption_rate": _share(expected_corrupted, clean) if clean else None,
        "corruption_rate_check": (
            "n/a"
            if not clean
            else "ok"
            if abs(corrupted - expected_corrupted) <= 3 * math.sqrt(corrupted_variance) + 1e-9
            else "OFF"
        ),
        "forced_examples": forced,
        "displacement_ranges": {
            "configured": {
                "jitter_max": cfg["jitter"] * 1000,
                "edit": [v * 1000 for v in cfg["edit_displacement"]],
                "remove_min": cfg["remove_displacement"] * 1000,
            },
            "realised": {"jitter": ranges["none"], "edit": ranges["position"], "remove": ranges["far"]},
            "disjoint": jitter_max < edit_lo <= edit_hi < far_lo,
        },
        "violations": dict(violations),
        "files": len(files),
        "bytes": sum(info.size for info in fs.get_file_info(files)),
    }


__all__ = ["example_files", "mixture_stats"]
