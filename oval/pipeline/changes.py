"""Why committed shards are computed again: what a table's fingerprint hashed when they were made (kept in
run.json as `inputs`) against what it hashes now, said in a line a user can act on.

A config change is named by its key (`judge.image: "plain" -> "annotated"`), a model's by the field of its
identity that changed, a code change by the stage's version, and a table that changed only because a table
it reads did says which. Superseded shards are deleted when a run is planned, so a user who did not mean the
change (an edited config file, an upgraded OVAL) learns from these lines what it cost, and `--plan` shows
them before anything is deleted.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

from oval.rundir import RunFile

MAX_REASONS = 3  # per table; the rest are counted
MAX_VALUE_CHARS = 40
_UNSET = object()


def _flat(value: Any, prefix: str) -> dict[str, Any]:
    """Nested mappings as dotted keys (`judge.image`); lists and scalars are values."""
    if not isinstance(value, dict):
        return {prefix.rstrip("."): value}
    out: dict[str, Any] = {}
    for key, item in value.items():
        out.update(_flat(item, f"{prefix}{key}."))
    return out


def _show(value: Any) -> str:
    if value is _UNSET:
        return "unset"
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."


def _diffs(old: Any, new: Any, prefix: str) -> list[str]:
    a, b = _flat(old, prefix), _flat(new, prefix)
    keys = sorted(a.keys() | b.keys())
    return [
        f"{k}: {_show(a.get(k, _UNSET))} -> {_show(b.get(k, _UNSET))}"
        for k in keys
        if a.get(k, _UNSET) != b.get(k, _UNSET)
    ]


def _leaf(line: str) -> str:
    """A diff line without the path of its key: 'judge.image: a -> b' -> 'image: a -> b'."""
    key, _, change = line.partition(": ")
    return f"{key.rsplit('.', 1)[-1]}: {change}"


def fingerprint_change(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """What differs between two tables' fingerprint parts (`oval.pipeline.fingerprint.fingerprint_parts`)."""
    if "stage" not in new:  # frames: the dataset, its root, the shard size
        return _diffs(old, new, "")
    stage = new["stage"]
    reasons = []
    if old.get("version") != new["version"]:
        reasons.append(f"{stage} code version {_show(old.get('version', _UNSET))} -> {_show(new['version'])}")
    reasons += _diffs(old.get("config", {}), new["config"], f"{stage}.")
    # A fake model's identity carries the stage config it reads: that change is named once, by its key.
    named = {_leaf(line) for line in reasons}
    old_adapters, new_adapters = old.get("adapters", {}), new["adapters"]
    for kind in sorted(old_adapters.keys() | new_adapters.keys()):
        before, after = old_adapters.get(kind, {}), new_adapters.get(kind, {})
        if before != after:
            reasons += [f"the {kind}'s {line}" for line in _diffs(before, after, "") if _leaf(line) not in named]
    if old.get("seed") != new["seed"]:
        reasons.append(f"seed: {_show(old.get('seed', _UNSET))} -> {_show(new['seed'])}")
    if not reasons:
        old_up = old.get("upstream", {})
        changed = [t for t, fp in new["upstream"].items() if old_up.get(t) != fp]
        if changed:
            reasons.append(f"{'its inputs' if len(changed) > 1 else 'its input'} {', '.join(changed)} changed")
    return reasons


def superseded_lines(
    superseded: dict[str, Counter[str]],
    previous: RunFile | None,
    parts: dict[str, dict[str, Any]],
    fingerprints: dict[str, str],
) -> list[str]:
    """One line per table with shards made under another fingerprint (table -> their old fingerprints,
    counted), saying what changed as far as the previous run.json tells."""
    lines = []
    for table, olds in superseded.items():
        reasons: list[str] = []
        for old_fp, _ in olds.most_common():
            if old_fp == fingerprints[table]:
                why = ["its commit markers are of an older format"]
            elif previous is not None and previous.fingerprints.get(table) == old_fp and table in previous.inputs:
                why = fingerprint_change(previous.inputs[table], parts[table]) or ["OVAL's code changed"]
            elif previous is not None and previous.fingerprints.get(table) == old_fp:
                why = [f"the run.json of OVAL {previous.oval_version} does not record what changed"]
            elif previous is None:
                why = ["no run.json says what they were made under"]
            else:  # e.g. made by a run whose config was changed again before it finished
                why = ["made under an older config than the one run.json records"]
            reasons += [r for r in why if r not in reasons]
        shown = "; ".join(reasons[:MAX_REASONS])
        more = f"; and {len(reasons) - MAX_REASONS} more" if len(reasons) > MAX_REASONS else ""
        n = sum(olds.values())
        lines.append(f"{table}: {n} shard{'s' if n != 1 else ''} made under another fingerprint ({shown}{more})")
    return lines


__all__ = ["fingerprint_change", "superseded_lines"]
