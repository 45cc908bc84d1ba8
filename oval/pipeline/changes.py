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
from collections.abc import Callable
from typing import Any

from oval.pipeline.frames import FrameCommit
from oval.rundir import RunFile

MAX_REASONS = 3  # per table; the rest are counted
Excluded = Callable[[str | None], bool] | None  # whether the run's exclusions name a scene (None: none do)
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


def config_changes(old: Any, new: Any) -> list[str]:
    """Each dotted key whose value differs between two configs as JSON, as `key: old -> new`."""
    return _diffs(old, new, "")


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
            reasons += [r for r in _why(table, old_fp, previous, parts, fingerprints) if r not in reasons]
        n = sum(olds.values())
        lines.append(f"{table}: {_shards(n)} made under another fingerprint ({_joined(reasons)})")
    return lines


def _why(
    table: str, old_fp: str, previous: RunFile | None, parts: dict[str, dict[str, Any]], fingerprints: dict[str, str]
) -> list[str]:
    """What changed since shards of `table` were made under `old_fp`, as far as the previous run.json tells."""
    if not old_fp:
        return ["a missing or unreadable commit marker"]
    if old_fp == fingerprints[table]:
        return ["its commit markers are of an older format"]
    if previous is not None and previous.fingerprints.get(table) == old_fp and table in previous.inputs:
        return fingerprint_change(previous.inputs[table], parts[table]) or ["OVAL's code changed"]
    if previous is not None and previous.fingerprints.get(table) == old_fp:
        return [f"the run.json of OVAL {previous.oval_version} does not record what changed"]
    if previous is None:
        return ["no run.json says what they were made under"]
    return ["made under an older config than the one run.json records"]  # e.g. changed again before it finished


def _shards(n: int) -> str:
    return f"{n:,} shard{'s' if n != 1 else ''}"


def _joined(reasons: list[str]) -> str:
    more = f"; and {len(reasons) - MAX_REASONS} more" if len(reasons) > MAX_REASONS else ""
    return "; ".join(reasons[:MAX_REASONS]) + more


def frames_lines(
    commit: FrameCommit,
    previous: RunFile | None,
    parts: dict[str, dict[str, Any]],
    fingerprints: dict[str, str],
    excluded: Excluded = None,
) -> list[tuple[str, str]]:
    """The frame shards a listing replaces or no longer fills, with the stage tables' shards that go with
    them: (line, what a run does with them). `excluded` tells the scenes the run's exclusions name now."""
    reasons: list[str] = []
    if not (commit.replaced or commit.damaged or commit.unlisted):
        return []
    for old_fp, _ in commit.replaced.most_common():
        if old_fp and old_fp == fingerprints["frames"]:  # the same config, another listing
            if commit.gone or commit.added:
                now = _now_excluded(commit.gone_scenes, excluded)
                of_them = f", {now:,} of them now excluded, and" if now else ","
                why = [f"{commit.gone:,} images no longer listed{of_them} {commit.added:,} new"]
            else:
                why = ["their images are listed in another order"]
        else:
            why = _why("frames", old_fp, previous, parts, fingerprints)
        reasons += [r for r in why if r not in reasons]
    if commit.damaged:
        reasons.append(f"{commit.damaged:,} whose files no longer match their markers")
    lines = []
    replaced = sum(commit.replaced.values()) + commit.damaged
    if replaced:
        line = f"frames: {_shards(replaced)} replaced ({_joined(reasons)}){_with(commit.dropped)}"
        lines.append((line, "deleted, computing again"))
    if commit.unlisted:
        line = f"frames: {_shards(commit.unlisted)} no longer used (this listing fills fewer shards)"
        line += _with(commit.unlisted_dropped)
        lines.append((line, "deleted"))
    return lines


def _now_excluded(scenes: Counter[str | None], excluded: Excluded) -> int:
    """How many of the images of `scenes` (scene -> images) are of scenes the run's exclusions now name."""
    return sum(n for scene, n in scenes.items() if excluded is not None and excluded(scene))


def lost_images(commit: FrameCommit, excluded: Excluded = None) -> str | None:
    """What a run under the config that listed these images before would lose, when images it labelled are
    no longer listed, nor excluded now (an exclusion list that grew is meant), and shards were computed from
    them (a run stops there, unless `oval label --dataset-changed`); None when it loses nothing."""
    lost = commit.gone + commit.unlisted_images - _now_excluded(commit.gone_scenes + commit.unlisted_scenes, excluded)
    work = commit.dropped + commit.unlisted_dropped
    if lost <= 0 or not work:
        return None
    return (
        f"{lost:,} images of this run are no longer listed under the config that listed them, and "
        f"{_shards(work)} were computed from them"
    )


def repaired_line(problem: str, kept: int, plan: bool) -> str:
    """A damaged frame shard the listing gives back byte for byte (`FrameCommit.repaired`), with the stage
    shards computed from it, which stay."""
    done = "a run writes it again from the listing" if plan else "written again from the listing"
    return f"{problem}: {done}, byte for byte what its marker records, so the {_shards(kept)} computed from it stay"


def _with(dropped: int) -> str:
    return f", with the {_shards(dropped)} computed from them" if dropped else ""


__all__ = [
    "config_changes",
    "fingerprint_change",
    "frames_lines",
    "lost_images",
    "repaired_line",
    "superseded_lines",
]
