"""Why committed shards are computed again, in the words a user reads before they are deleted."""

from collections import Counter

from oval.config import build_config
from oval.pipeline.changes import fingerprint_change, superseded_lines
from oval.pipeline.fingerprint import fingerprint_parts, fingerprints_of, stage_fingerprints
from oval.rundir import RunFile


def _run(**values):
    return build_config({"dataset": "demo", "root": "data/demo", "run_dir": "/tmp/oval-changes", **values})


def _describe(**changes):
    part = {
        "stage": "describe",
        "version": 3,
        "config": {"max_asks": 2, "max_label_words": 6},
        "adapters": {"captioner": {"kind": "dam", "view_size": 384}, "condenser": {"kind": "qwen", "prompt": "ab12"}},
        "upstream": {"frames": "f1", "proposals": "p1"},
        "seed": 0,
    }
    return {**part, **changes}


def test_the_parts_hash_to_the_fingerprints_and_name_a_config_change_by_its_key():
    """The stored parts give exactly the run's fingerprints; a changed describe setting is named by its key,
    and each table after it by the inputs that changed."""
    old, new = _run(), _run(describe={"max_asks": 3})
    assert fingerprints_of(fingerprint_parts(old)) == stage_fingerprints(old)
    before, after = fingerprint_parts(old), fingerprint_parts(new)
    assert fingerprint_change(before["descriptions"], after["descriptions"]) == ["describe.max_asks: 2 -> 3"]
    assert fingerprint_change(before["judgments"], after["judgments"]) == ["its input descriptions changed"]
    assert fingerprint_change(before["proposals"], after["proposals"]) == []
    assert fingerprint_change(before["frames"], fingerprint_parts(_run(shard_size=16))["frames"]) == [
        "shard_size: 32 -> 16"
    ]


def test_a_model_code_or_seed_change_is_named():
    captioner = {
        "captioner": {"kind": "dam", "view_size": 384, "view_steps": 4},
        "condenser": {"kind": "qwen", "prompt": "ab12"},
    }
    assert fingerprint_change(_describe(), _describe(adapters=captioner)) == ["the captioner's view_steps: unset -> 4"]
    assert fingerprint_change(_describe(), _describe(version=4, seed=7)) == [
        "describe code version 3 -> 4",
        "seed: 0 -> 7",
    ]
    long = {**captioner, "condenser": {"kind": "qwen", "prompt": "9f" * 40}}
    (line,) = fingerprint_change(_describe(adapters=captioner), _describe(adapters=long))
    assert line.startswith('the condenser\'s prompt: "ab12" -> "9f9f') and line.endswith("...") and len(line) < 90


def test_each_line_says_how_much_it_knows():
    parts = {"descriptions": _describe(version=4)}
    new_fp = {"descriptions": "new"}
    recorded = RunFile(oval_version="0.9", config={}, fingerprints={"descriptions": "old"}, shards=2,
                       inputs={"descriptions": _describe()})  # fmt: skip
    older = RunFile(oval_version="0.8", config={}, fingerprints={"descriptions": "old"}, shards=2)
    one = {"descriptions": Counter({"old": 2})}
    assert superseded_lines(one, recorded, parts, new_fp) == [
        "descriptions: 2 shards made under another fingerprint (describe code version 3 -> 4)"
    ]
    assert superseded_lines(one, older, parts, new_fp) == [
        "descriptions: 2 shards made under another fingerprint (the run.json of OVAL 0.8 does not record what changed)"
    ]
    mixed = {"descriptions": Counter({"old": 1, "older": 1, "new": 1})}
    assert superseded_lines(mixed, recorded, parts, new_fp) == [
        "descriptions: 3 shards made under another fingerprint (describe code version 3 -> 4; made under an older "
        "config than the one run.json records; its commit markers are of an older format)"
    ]
    assert superseded_lines({"descriptions": Counter({"old": 1})}, None, parts, new_fp) == [
        "descriptions: 1 shard made under another fingerprint (no run.json says what they were made under)"
    ]
