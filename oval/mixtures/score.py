"""`oval score`: a model's answers on a mixture, scored as the paper scores them.

ADD, the paper's metric (with `--truth`): on the empty-map ADD examples of images the dataset annotates,
R_pos is the share of ground-truth instances whose mask holds a predicted anchor, each prediction matched
to at most one instance (in answer order, to a free instance that contains it: one whose category equals
the label first, then the smallest); R_obj is the share whose matched prediction's label equals the
instance's category after `normalize_name` (case, whitespace, articles, a plural s), no synonyms, so, as
the paper says, a lower bound. `r_obj_synonyms` also accepts the dataset's own synonyms (LVIS, demo) and is
n/a where the dataset has none. Loop rate (answers that repeat an object) and objects per example too.
ADD against OVAL's own accepted objects (`add_pseudo`, no ground truth needed) is reported apart, empty-map
and partial-context examples separately: a point inside an object's box, a label equal to it or one of its
synonyms. It measures agreement with the pseudo-labels, not the paper's R_pos / R_obj.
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
from collections.abc import Iterable, Iterator
from typing import Any

import pyarrow.parquet as pq

from oval.datasets.truth import GroundTruth, normalize_name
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


def _adds(ops: list[dict[str, Any]], q: int | None) -> list[tuple[dict[str, Any], tuple[float, float]]]:
    adds = [(op, _point(op, q)) for op in ops if op["op"] == "add"]
    return [(op, p) for op, p in adds if p is not None]


def _looped(adds: list[tuple[dict[str, Any], tuple[float, float]]]) -> bool:
    return any(
        a.get("label") == b.get("label") and math.dist(pa, pb) < LOOP_DISTANCE
        for i, (a, pa) in enumerate(adds)
        for b, pb in adds[i + 1 :]
    )


def _score_add_pseudo(ex: dict[str, Any], ops: list[dict[str, Any]], q: int | None, acc: Counter[str]) -> None:
    adds = _adds(ops, q)
    missing = [t for t in ex["truth"] if not t["in_context"]]
    part = "empty" if ex["subtask"] == "empty" else "partial"
    acc[f"{part}_examples"] += 1
    acc[f"{part}_targets"] += len(missing)
    acc[f"{part}_predicted"] += len(adds)
    for need_label, key in ((False, f"{part}_pos"), (True, f"{part}_obj")):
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
    acc[f"{part}_loops"] += _looped(adds)


def match_instances(
    adds: list[tuple[dict[str, Any], tuple[float, float]]], instances: list[Any]
) -> dict[int, str | None]:
    """Instance index -> the label of the prediction matched to it: each prediction, in answer order, takes
    one free instance whose mask holds its anchor (one whose category equals its label first, then the
    smallest, then the first)."""
    areas = [int(inst.mask.sum()) for inst in instances]
    names = [normalize_name(inst.category) for inst in instances]
    matched: dict[int, str | None] = {}
    for op, (x, y) in adds:
        label = op.get("label") if isinstance(op.get("label"), str) else None
        norm = normalize_name(label) if label else None
        hits = []
        for k, inst in enumerate(instances):
            h, w = inst.mask.shape
            px, py = min(w - 1, max(0, int(x * w / 1000))), min(h - 1, max(0, int(y * h / 1000)))
            if k not in matched and inst.mask[py, px]:
                hits.append(k)
        if hits:
            matched[min(hits, key=lambda k: (names[k] != norm, areas[k], k))] = label
    return matched


def _score_add_truth(
    ex: dict[str, Any], ops: list[dict[str, Any]], q: int | None, truth: GroundTruth, acc: Counter[str]
) -> None:
    if ex["dataset"] != truth.name:
        acc["truth_other_dataset"] += 1
        return
    if ex["image_id"] not in truth:
        acc["truth_unannotated"] += 1
        return
    instances = truth.instances(ex["image_id"])
    adds = _adds(ops, q)
    matched = match_instances(adds, instances)
    acc["truth_examples"] += 1
    acc["truth_instances"] += len(instances)
    acc["truth_predicted"] += len(adds)
    acc["truth_loops"] += _looped(adds)
    for k, label in matched.items():
        inst = instances[k]
        acc["truth_pos"] += 1
        if label is None:
            continue
        norm = normalize_name(label)
        acc["truth_obj"] += norm == normalize_name(inst.category)
        acc["truth_obj_syn"] += norm in {normalize_name(n) for n in (inst.category, *inst.synonyms)}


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


def _add_block(acc: Counter[str], part: str) -> dict[str, Any]:
    return {
        "examples": acc[f"{part}_examples"],
        "targets": acc[f"{part}_targets"],
        "r_pos": _div(acc[f"{part}_pos"], acc[f"{part}_targets"]),
        "r_obj": _div(acc[f"{part}_obj"], acc[f"{part}_targets"]),
        "loop_rate": _div(acc[f"{part}_loops"], acc[f"{part}_examples"]),
        "objects_per_example": _div(acc[f"{part}_predicted"], acc[f"{part}_examples"]),
    }


def _truth_block(acc: Counter[str], truth: GroundTruth) -> dict[str, Any]:
    if not acc["truth_examples"]:
        raise ReportError(
            f"--truth {truth.name}: no scored empty-map ADD example is of an image {truth.source} annotates "
            f"({acc['truth_other_dataset']} of another dataset, {acc['truth_unannotated']} not annotated)"
        )
    n = acc["truth_instances"]
    return {
        "truth": f"{truth.name}: {truth.source}",
        "examples": acc["truth_examples"],
        "instances": n,
        "r_pos": _div(acc["truth_pos"], n),
        "r_obj": _div(acc["truth_obj"], n),
        "r_obj_synonyms": _div(acc["truth_obj_syn"], n) if truth.has_synonyms else None,
        "loop_rate": _div(acc["truth_loops"], acc["truth_examples"]),
        "objects_per_example": _div(acc["truth_predicted"], acc["truth_examples"]),
        "skipped_other_dataset": acc["truth_other_dataset"],
        "skipped_unannotated": acc["truth_unannotated"],
    }


def _read_examples(out: str, manifest: dict[str, Any]) -> Iterator[dict[str, Any]]:
    from oval.rundir import RunStore

    fs = RunStore.open(out, create=False).fs  # the mixture may be on object storage
    columns = ["example_id", "dataset", "image_id", "task", "subtask", "context", "truth"]
    for path in example_files(out, manifest):
        with fs.open_input_file(path) as handle:
            batches = list(pq.ParquetFile(handle).iter_batches(columns=columns))
        for batch in batches:
            yield from batch.to_pylist()


def score_mixture(
    out: str, manifest: dict[str, Any], predictions: str, truth: GroundTruth | None = None
) -> dict[str, Any]:
    preds, problems = load_predictions(predictions)
    result = score_examples(_read_examples(out, manifest), preds, manifest["recipe"].get("quantize"), truth)
    if not result["scored"]:
        raise ReportError(f"{predictions}: none of its ids is an example of {out}")
    result["problems"] = dict(problems) | result["problems"]
    return result


def score_examples(
    examples: Iterable[dict[str, Any]],
    preds: dict[str, list[dict[str, Any]]],
    quantize: int | None = None,
    truth: GroundTruth | None = None,
) -> dict[str, Any]:
    """The scores of `preds` (example id -> operations) on `examples` (rows of a mixture's examples table)."""
    acc: Counter[str] = Counter()
    total = 0
    for ex in examples:
        total += 1
        ops = preds.get(ex["example_id"])
        if ops is None:
            continue
        acc["scored"] += 1
        if ex["task"] == "add":
            _score_add_pseudo(ex, ops, quantize, acc)
            if truth is not None and ex["subtask"] == "empty":
                _score_add_truth(ex, ops, quantize, truth, acc)
        else:
            _score_fix(ex, ops, quantize, acc)
    dec_p, dec_r = _div(acc["tp"], acc["tp"] + acc["fp"]), _div(acc["tp"], acc["tp"] + acc["fn"])
    return {
        "examples": total,
        "scored": acc["scored"],
        "coverage": _div(acc["scored"], total),
        "problems": {"unknown ids": acc["fix_unknown_ids"]} if acc["fix_unknown_ids"] else {},
        "add": None if truth is None or not acc["scored"] else _truth_block(acc, truth),
        "add_pseudo": {"empty": _add_block(acc, "empty"), "partial": _add_block(acc, "partial")},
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


__all__ = ["load_predictions", "match_instances", "score_examples", "score_mixture"]
