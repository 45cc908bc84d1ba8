"""`oval score`: a model's answers on a mixture, scored as the paper scores them.

ADD: R_pos (a predicted point inside a missing object's box), R_obj (inside it and the label right,
synonym-aware), loop rate (examples whose answer repeats an object) and objects per example.
EDIT-REMOVE (paper table "Fix-tasks (EDIT-REMOVE) evaluation metrics"), micro-averaged over every context
entry: the decision layer (touch = edit or remove; Dec P, Dec R, Dec F1, FalseTouch), the action-type layer
(Edit R, Rem R) and the quality layer (label accuracy among label corruptions the model chose to edit,
Pos ok among position corruptions it chose to edit: the predicted point is closer to the truth than the
shown one). Removing either entry of a duplicated pair counts as removing the duplicate. An undefined
metric (zero denominator) is None, shown as n/a.

Predictions are JSONL, one object per example: {"id": example_id, "output": "<the model's answer text>"}
or {"id": ..., "operations": [...]}. An answer that is not a JSON list counts as empty and is reported.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from typing import Any

import pyarrow.parquet as pq

from oval.mixtures.build import dequantize
from oval.mixtures.stats import example_files
from oval.reports.runs import ReportError

LOOP_DISTANCE = 10  # two added objects with one label closer than this (0-1000 units) are a repetition


def _div(a: float, b: float) -> float | None:
    return a / b if b else None


def load_predictions(path: str) -> tuple[dict[str, list[dict[str, Any]]], Counter[str]]:
    preds: dict[str, list[dict[str, Any]]] = {}
    problems: Counter[str] = Counter()
    with open(path, encoding="utf-8") as f:
        for line_no, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as exc:
                raise ReportError(f"{path}: line {line_no} is not JSON ({exc.msg})") from exc
            if not isinstance(record, dict) or "id" not in record:
                raise ReportError(f"{path}: line {line_no} has no 'id'")
            ops = record.get("operations")
            if ops is None:
                try:
                    ops = json.loads(record.get("output", ""))
                except (json.JSONDecodeError, TypeError):
                    problems["answer is not JSON"] += 1
                    ops = []
            if not isinstance(ops, list):
                problems["answer is not a list"] += 1
                ops = []
            clean = [op for op in ops if isinstance(op, dict) and op.get("op") in ("add", "edit", "remove")]
            problems["operations ignored (malformed)"] += len(ops) - len(clean)
            preds[str(record["id"])] = clean
    return preds, problems


def _point(op: dict[str, Any], quantize: int | None) -> tuple[float, float] | None:
    p = op.get("point")
    if isinstance(p, list | tuple) and len(p) == 2 and all(isinstance(v, int | float) for v in p):
        return dequantize(p[0], quantize), dequantize(p[1], quantize)  # type: ignore[arg-type]
    return None


def _label_ok(label: Any, truth: str, synonyms: list[str]) -> bool:
    return isinstance(label, str) and label.strip().lower() in {truth, *synonyms}


def _score_add(ex: dict[str, Any], ops: list[dict[str, Any]], q: int | None, acc: Counter[str]) -> None:
    adds = [(op, _point(op, q)) for op in ops if op["op"] == "add"]
    adds = [(op, p) for op, p in adds if p is not None]
    missing = [t for t in ex["truth"] if not t["in_context"]]
    acc["add_examples"] += 1
    acc["add_targets"] += len(missing)
    acc["add_predicted"] += len(adds)
    for need_label, key in ((False, "add_pos"), (True, "add_obj")):
        free = list(missing)
        for op, (x, y) in adds:
            # Of the free objects whose box holds the point, the one whose anchor is nearest: boxes overlap,
            # and the first box in list order would steal another object's match.
            hits = [
                t
                for t in free
                if t["box_x0"] <= x <= t["box_x1"]
                and t["box_y0"] <= y <= t["box_y1"]
                and (not need_label or _label_ok(op.get("label"), t["label"], t["synonyms"]))
            ]
            hit = min(hits, key=lambda t: math.dist((x, y), (t["x"], t["y"])), default=None)
            if hit is not None:
                free.remove(hit)
                acc[key] += 1
    looped = any(
        a.get("label") == b.get("label") and math.dist(pa, pb) < LOOP_DISTANCE
        for i, (a, pa) in enumerate(adds)
        for b, pb in adds[i + 1 :]
    )
    acc["add_loops"] += looped


def _score_fix(ex: dict[str, Any], ops: list[dict[str, Any]], q: int | None, acc: Counter[str]) -> None:
    by_id = {e["id"]: e for e in ex["context"]}
    pred: dict[int, dict[str, Any]] = {}
    for op in ops:
        if op["op"] in ("edit", "remove") and op.get("id") in by_id:
            if pred.get(op["id"], {}).get("op") != "remove":  # a remove is not undone by a later edit
                pred[op["id"]] = op
        elif op["op"] in ("edit", "remove"):
            acc["fix_unknown_ids"] += 1
    for e in ex["context"]:  # either copy of a duplicated object may go
        if e["corruption"] == "duplicate" and e["pair"] in by_id:
            orig = e["pair"]
            if pred.get(orig, {}).get("op") == "remove" and e["id"] not in pred:
                pred[e["id"]] = pred.pop(orig)
    acc["fix_examples"] += 1
    for e in ex["context"]:
        action = pred.get(e["id"], {}).get("op", "keep")
        truth = e["action"]
        touched, needed = action != "keep", truth != "keep"
        acc["tp" if touched and needed else "fp" if touched else "fn" if needed else "tn"] += 1
        if truth == "edit":
            acc["edit_total"] += 1
            if action == "edit":
                acc["edit_tp"] += 1
                op = pred[e["id"]]
                if e["corruption"] == "label":
                    acc["label_n"] += 1
                    acc["label_ok"] += _label_ok(op.get("label"), e["clean_label"], e["synonyms"])
                elif e["corruption"] == "position":
                    acc["pos_n"] += 1
                    p = _point(op, q)
                    before = math.dist((e["x"], e["y"]), (e["clean_x"], e["clean_y"]))
                    acc["pos_ok"] += p is not None and math.dist(p, (e["clean_x"], e["clean_y"])) < before
        elif truth == "remove":
            acc["remove_total"] += 1
            acc["remove_tp"] += action == "remove"


def score_mixture(out: str, manifest: dict[str, Any], predictions: str) -> dict[str, Any]:
    preds, problems = load_predictions(predictions)
    quantize = manifest["recipe"].get("quantize")
    acc: Counter[str] = Counter()
    total = 0
    from oval.rundir import RunStore

    fs = RunStore.open(out, create=False).fs  # the mixture may be on object storage
    for path in example_files(out, manifest):
        with fs.open_input_file(path) as handle:
            batches = list(pq.ParquetFile(handle).iter_batches(columns=["example_id", "task", "context", "truth"]))
        for batch in batches:
            for ex in batch.to_pylist():
                total += 1
                ops = preds.get(ex["example_id"])
                if ops is None:
                    continue
                acc["scored"] += 1
                (_score_add if ex["task"] == "add" else _score_fix)(ex, ops, quantize, acc)
    if not acc["scored"]:
        raise ReportError(f"{predictions}: none of its ids is an example of {out}")
    dec_p, dec_r = _div(acc["tp"], acc["tp"] + acc["fp"]), _div(acc["tp"], acc["tp"] + acc["fn"])
    return {
        "examples": total,
        "scored": acc["scored"],
        "coverage": acc["scored"] / total,
        "problems": dict(problems) | ({"unknown ids": acc["fix_unknown_ids"]} if acc["fix_unknown_ids"] else {}),
        "add": {
            "examples": acc["add_examples"],
            "r_pos": _div(acc["add_pos"], acc["add_targets"]),
            "r_obj": _div(acc["add_obj"], acc["add_targets"]),
            "loop_rate": _div(acc["add_loops"], acc["add_examples"]),
            "objects_per_example": _div(acc["add_predicted"], acc["add_examples"]),
        },
        "edit_remove": {
            "examples": acc["fix_examples"],
            "entries": acc["tp"] + acc["fp"] + acc["fn"] + acc["tn"],
            "dec_p": dec_p,
            "dec_r": dec_r,
            "dec_f1": None
            if dec_p is None or dec_r is None or dec_p + dec_r == 0
            else 2 * dec_p * dec_r / (dec_p + dec_r),
            "false_touch": _div(acc["fp"], acc["fp"] + acc["tn"]),
            "edit_r": _div(acc["edit_tp"], acc["edit_total"]),
            "rem_r": _div(acc["remove_tp"], acc["remove_total"]),
            "label_acc": _div(acc["label_ok"], acc["label_n"]),
            "pos_ok": _div(acc["pos_ok"], acc["pos_n"]),
        },
    }


__all__ = ["load_predictions", "score_mixture"]
