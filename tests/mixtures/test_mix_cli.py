"""`oval mix`, `oval mix stats` and `oval score` through the CLI, on a labeled demo run."""

import json

import duckdb
import pytest
from typer.testing import CliRunner

from oval.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def mixture(demo_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("mix") / "m"
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _examples(out) -> list[dict]:
    rel = duckdb.sql(f"select example_id, task, subtask, target, context from '{out}/examples/*.parquet'")
    cols = [d[0] for d in rel.description]
    return [dict(zip(cols, row, strict=True)) for row in rel.fetchall()]


def test_mix_writes_conversations_a_structured_copy_and_a_manifest(mixture, demo_run):
    manifest = json.loads((mixture / "manifest.json").read_text())
    examples = _examples(mixture)
    lines = [json.loads(line) for p in sorted((mixture / "conversations").glob("*.jsonl")) for line in p.open()]
    assert len(lines) == len(examples) == manifest["stats"]["examples"] > 0
    first = lines[0]
    assert first["image"].endswith(".png") and [t["from"] for t in first["conversations"]] == ["human", "gpt"]
    assert first["conversations"][0]["value"].startswith("<image>\nScene map: ")
    assert manifest["recipe"]["add_share"] == 0.7 and manifest["seed"] == 0
    (inputs,) = manifest["inputs"].values()
    assert inputs["fingerprints"]["annotations"] and inputs["shards_used"] == 3
    assert len({e["example_id"] for e in examples}) == len(examples)


def test_grouping_annotations_shards_changes_the_files_never_an_example(mixture, demo_run, tmp_path):
    per_run_shard = tmp_path / "per-run-shard"
    config = tmp_path / "mix.yaml"
    config.write_text("objects_per_shard: 1\n")
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(per_run_shard), "--config", str(config)])
    assert result.exit_code == 0, result.output
    grouped = sorted((mixture / "conversations").glob("*.jsonl"))
    apart = sorted((per_run_shard / "conversations").glob("*.jsonl"))
    assert len(grouped) == 1 and len(apart) == 3  # the demo run's 3 shards hold ~150 rows, under 8,192
    assert grouped[0].read_text() == "".join(p.read_text() for p in apart)  # the same lines, in shard order
    marker = json.loads((mixture / "_commits" / "examples" / "shard-00000.json").read_text())
    assert marker["stats"]["source"] == f"{demo_run}#0-2" and marker["stats"]["source_shards"] == 3


def test_image_paths_are_relative_to_the_image_root_in_the_manifest(mixture, demo_run, demo_root, tmp_path):
    import os

    manifest = json.loads((mixture / "manifest.json").read_text())
    assert manifest["image_root"] == os.path.abspath(demo_root) and manifest["image_paths"] == "relative"
    lines = [json.loads(line) for p in sorted((mixture / "conversations").glob("*.jsonl")) for line in p.open()]
    assert all(not line["image"].startswith("/") for line in lines)
    assert all(os.path.isfile(os.path.join(manifest["image_root"], line["image"])) for line in lines)
    # The structured copy agrees, and a mixture built with --image-root one folder up names the extra folder.
    paths = {r[0] for r in duckdb.sql(f"select image_path from '{mixture}/examples/*.parquet'").fetchall()}
    assert paths == {line["image"] for line in lines}
    up = tmp_path / "up"
    parent = os.path.dirname(os.path.abspath(demo_root))
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(up), "--image-root", parent])
    assert result.exit_code == 0, result.output
    name = os.path.basename(os.path.abspath(demo_root))
    first = json.loads((up / "conversations" / "shard-00000.jsonl").read_text().splitlines()[0])
    assert (
        first["image"].startswith(f"{name}/")
        and json.loads((up / "manifest.json").read_text())["image_root"] == parent
    )
    full = tmp_path / "full"
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(full), "--absolute-paths"])
    assert result.exit_code == 0, result.output
    first = json.loads((full / "conversations" / "shard-00000.jsonl").read_text().splitlines()[0])
    assert os.path.isabs(first["image"]) and os.path.isfile(first["image"])
    wrong = runner.invoke(app, ["mix", str(demo_run), "--out", str(tmp_path / "w"), "--image-root", str(tmp_path)])
    assert wrong.exit_code == 2 and f"is not under --image-root {tmp_path}" in wrong.output
    both = runner.invoke(
        app, ["mix", str(demo_run), "--out", str(tmp_path / "b"), "--image-root", "/", "--absolute-paths"]
    )
    assert both.exit_code == 2 and "exclude each other" in both.output


def test_rerun_is_a_no_op_and_a_new_seed_rebuilds(mixture, demo_run):
    before = {e["example_id"] for e in _examples(mixture)}
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(mixture)])
    assert result.exit_code == 0 and "(0 computed" in result.output and "deleted" not in result.output
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(mixture), "--seed", "1"])
    assert result.exit_code == 0 and "(1 computed" in result.output  # the 3 run shards are one mixture shard
    # The rebuild says what it deleted and why, from the manifest of the build before.
    assert f"{mixture}: 1 mixture shard of another recipe or input deleted (recipe seed: 0 -> 1)\n" in result.output
    assert {e["example_id"] for e in _examples(mixture)}.isdisjoint(before)
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(mixture)])  # back to seed 0 for the other tests
    assert "(recipe seed: 1 -> 0)" in result.output


def test_mix_stats_shows_the_recipe_beside_the_realised_values(mixture):
    result = runner.invoke(app, ["mix", "stats", str(mixture)])
    assert result.exit_code == 0, result.output
    for text in ("ADD share of examples", "no-op share of EDIT-REMOVE", "disjoint", "invariant violations"):
        assert text in result.output


def _score(mixture, tmp_path, answers: dict[str, list], *args: str) -> dict:
    path = tmp_path / "pred.jsonl"
    path.write_text("".join(json.dumps({"id": k, "output": json.dumps(v)}) + "\n" for k, v in answers.items()))
    result = runner.invoke(app, ["score", str(mixture), str(path), "--out", str(tmp_path), *args])
    assert result.exit_code == 0, result.output
    return json.loads((tmp_path / "score.json").read_text())


def _ops(target: list[dict]) -> list[dict]:
    out = []
    for t in target:
        op = {"op": t["op"]}
        if t["id"] is not None:
            op["id"] = t["id"]
        if t["label"] is not None:
            op["label"] = t["label"]
        if t["x"] is not None:
            op["point"] = [t["x"], t["y"]]
        out.append(op)
    return out


def test_a_perfect_model_scores_perfectly(mixture, tmp_path):
    examples = _examples(mixture)
    result = _score(mixture, tmp_path, {e["example_id"]: _ops(e["target"]) for e in examples})
    assert result["coverage"] == 1.0
    fix = result["edit_remove"]
    assert result["add"] is None  # no --truth: the paper's ADD numbers need ground truth
    for add in result["add_pseudo"].values():
        assert add["r_pos"] == 1.0 and add["r_obj"] == 1.0 and add["loop_rate"] == 0.0
    if any(e["target"] for e in examples if e["task"] == "edit_remove"):
        assert fix["dec_p"] == fix["dec_r"] == fix["dec_f1"] == 1.0
    assert fix["false_touch"] == 0.0


def test_a_model_that_touches_everything_and_one_that_never_removes(mixture, tmp_path):
    examples = _examples(mixture)
    fix = [e for e in examples if e["task"] == "edit_remove"]
    keep = sum(c["action"] == "keep" for e in fix for c in e["context"])
    removes = sum(c["action"] == "remove" for e in fix for c in e["context"])
    edits = sum(c["action"] == "edit" for e in fix for c in e["context"])
    everything = {e["example_id"]: [{"op": "remove", "id": c["id"]} for c in e["context"]] for e in fix}
    result = _score(mixture, tmp_path, everything)["edit_remove"]
    assert result["false_touch"] == (1.0 if keep else None) and result["dec_r"] == (1.0 if removes + edits else None)
    assert result["rem_r"] == (1.0 if removes else None) and result["edit_r"] == (0.0 if edits else None)
    assert result["dec_p"] == pytest.approx((removes + edits) / (removes + edits + keep))

    never_remove = {e["example_id"]: [op for op in _ops(e["target"]) if op["op"] != "remove"] for e in fix}
    result = _score(mixture, tmp_path, never_remove)["edit_remove"]
    assert result["rem_r"] == (0.0 if removes else None) and result["edit_r"] == (1.0 if edits else None)
    assert result["false_touch"] == 0.0 and result["dec_p"] == (1.0 if edits else None)


def test_a_looping_model_is_caught(mixture, tmp_path):
    add = [e for e in _examples(mixture) if e["task"] == "add" and e["target"]]
    looping = {e["example_id"]: _ops(e["target"])[:1] * 3 for e in add}
    result = _score(mixture, tmp_path, looping)["add_pseudo"]
    n = result["empty"]["examples"] + result["partial"]["examples"]
    loops = sum(b["loop_rate"] * b["examples"] for b in result.values() if b["examples"])
    assert loops == n and all(b["objects_per_example"] == 3.0 for b in result.values() if b["examples"])


def test_add_on_the_demos_ground_truth_through_the_cli(mixture, demo_root, tmp_path):
    """Answering every empty-map ADD example with its image's ground-truth instances (at their interior
    points, with their names) is perfect; the pseudo-labels themselves are not, and R_obj <= R_pos."""
    from oval.datasets.truth import open_truth
    from oval.stages.anchor import interior_point

    truth = open_truth("demo", str(demo_root))
    rows = duckdb.sql(
        f"select example_id, image_id, target from '{mixture}/examples/*.parquet' "
        "where task = 'add' and subtask = 'empty'"
    ).fetchall()
    assert rows
    answers, instances = {}, 0
    for eid, iid, _ in rows:
        ops = []
        for inst in truth.instances(iid):
            x, y = interior_point(inst.mask)
            ops.append(
                {
                    "op": "add",
                    "label": inst.category,
                    "point": [round((x + 0.5) * 1000 / 640), round((y + 0.5) * 1000 / 480)],
                }
            )
            instances += 1
        answers[eid] = ops
    path = tmp_path / "gt.jsonl"
    path.write_text("".join(json.dumps({"id": k, "operations": v}) + "\n" for k, v in answers.items()))
    result = runner.invoke(
        app, ["score", str(mixture), str(path), "--truth", "demo", "--root", str(demo_root), "--out", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    add = json.loads((tmp_path / "score.json").read_text())["add"]
    assert add["examples"] == len(rows) and add["instances"] == instances
    assert add["r_pos"] == add["r_obj"] == 1.0
    assert "r_obj" in result.output and "add vs pseudo-labels (empty)" in result.output

    pseudo = {eid: _ops(target) for eid, _, target in rows}
    add = _score(mixture, tmp_path, pseudo, "--truth", "demo", "--root", str(demo_root))["add"]
    assert 0 < add["r_obj"] <= add["r_pos"] < 1.0

    for args, message in (
        (["--truth", "demo"], "--truth and --root go together"),
        (["--truth", "scannet", "--root", str(tmp_path)], "dataset 'scannet' has no instance ground truth"),
        (["--truth", "coco", "--root", str(tmp_path)], "no annotations/instances_<split>.json under"),
    ):
        result = runner.invoke(app, ["score", str(mixture), str(path), *args])
        assert result.exit_code != 0 and message in result.output, result.output


def test_scoring_names_bad_prediction_files(mixture, tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"id": "x", "output": "[]"}\nnot json\n')
    result = runner.invoke(app, ["score", str(mixture), str(bad)])
    assert result.exit_code == 2 and "bad.jsonl: line 2 is not JSON" in result.output


def test_a_run_without_accepted_objects_gives_an_error_not_an_empty_table(demo_run, tmp_path):
    import shutil

    from oval.rundir import RunStore, marked_shards
    from tests.rundir.helpers import recommit

    run = tmp_path / "run"
    shutil.copytree(demo_run, run, ignore=shutil.ignore_patterns("reports"))
    for shard in marked_shards(RunStore.open(str(run), create=False), "annotations"):
        recommit(run, "annotations", shard, lambda rows: [{**r, "verdict": "reject"} for r in rows])
    result = runner.invoke(app, ["mix", str(run), "--out", str(tmp_path / "m")])
    assert result.exit_code == 1
    assert f"error: no examples: the runs {run} have no accepted objects to build from" in result.output
    assert "OVERLAP" not in result.output


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("q_mn: 0.1\n", "q_mn: unknown key; did you mean 'q_min'?"),
        ("q_min: 0.5\nq_max: 0.1\n", "config: need q_min <= q_max"),
        ("order: spatal\n", "order: 'spatal' is not one of spatial, random; did you mean 'spatial'?"),
    ],
)
def test_a_wrong_mixture_config_is_one_line_naming_the_file_and_the_key(demo_run, tmp_path, yaml_text, message):
    config = tmp_path / "mix.yaml"
    config.write_text(yaml_text)
    out = tmp_path / "never"
    result = runner.invoke(app, ["mix", str(demo_run), "--out", str(out), "--config", str(config)])
    assert result.exit_code == 2, result.output
    assert result.output.startswith(f"error: invalid config: {config}: {message}"), result.output
    assert "Traceback" not in result.output and "errors.pydantic.dev" not in result.output
    assert not out.exists()


@pytest.fixture
def compacted_copy(demo_run, tmp_path, monkeypatch):
    """A copy of the demo run compacted again into parts of at least 60 rows with row groups of 100: its 3
    shards of ~55 rows then span two parts and three row groups, and the second shard crosses from one row
    group into the next, as shards of a paper-scale run's 10.7 M rows do."""
    import shutil

    from oval.rundir import RunDir
    from oval.rundir import compact as compact_module
    from oval.rundir.compact import REPORT_TABLES, compact

    copy = tmp_path / "run"
    shutil.copytree(demo_run, copy)
    monkeypatch.setattr(compact_module, "ROW_GROUP", 100)
    rd = RunDir.open(str(copy))
    compact(rd.store, rd.tables, {t: [rd.current(t, s) for s in rd.shard_ids] for t in REPORT_TABLES}, 60)
    return copy


def _mixture_content(out) -> tuple:
    import pyarrow.parquet as pq

    examples = [pq.read_table(p).drop_columns(["run"]) for p in sorted((out / "examples").glob("*.parquet"))]
    lines = [p.read_bytes() for p in sorted((out / "conversations").glob("*.jsonl"))]
    manifest = json.loads((out / "manifest.json").read_text())
    return [t.to_pylist() for t in examples], lines, manifest["stats"]["examples"], manifest["shards"]


def test_a_compacted_run_gives_the_examples_its_shard_files_give(compacted_copy, tmp_path):
    """A complete run ends compacted; `oval mix` then reads row ranges of its few large files (one Ray task
    per row group) instead of one file and one marker per shard, and builds exactly the same mixture."""
    from oval.mixtures.driver import _tasks, _units
    from oval.rundir.layout import COMPACTED_FILE

    units, _, row_groups = _units([str(compacted_copy)], 40)
    assert len(units) == 3 and all("compacted" in u for u in units)
    starts = row_groups[str(compacted_copy)]
    assert len(starts) == 3 and starts[1] == 100
    first, second, _ = (u["compacted"]["start"] for u in units)
    assert first == 0 < second < 100 < second + sum(units[1]["compacted"]["rows"])  # the second crosses
    assert [[u["index"] for u in t] for t in _tasks(units, row_groups)] == [[0, 1], [2]]
    config = tmp_path / "mix.yaml"
    config.write_text("objects_per_shard: 40\n")

    def mix(out) -> str:
        result = runner.invoke(app, ["mix", str(compacted_copy), "--out", str(out), "--config", str(config)])
        assert result.exit_code == 0, result.output
        return result.output

    assert "(3 computed" in mix(tmp_path / "compacted")
    # A mixture shard lost is built again alone, from the row group it starts in.
    (tmp_path / "compacted" / "_commits" / "examples" / "shard-00001.json").unlink()
    (tmp_path / "compacted" / "conversations" / "shard-00001.jsonl").unlink()
    assert "(1 computed" in mix(tmp_path / "compacted")
    (compacted_copy / COMPACTED_FILE).unlink()  # now the same run is read from its shard files
    assert all("compacted" not in u for u in _units([str(compacted_copy)], 40)[0])
    mix(tmp_path / "shards")
    compacted, shards = _mixture_content(tmp_path / "compacted"), _mixture_content(tmp_path / "shards")
    assert compacted == shards and compacted[2] > 0 and compacted[3] == len(units)


def test_mixture_tasks_are_a_row_group_of_a_compacted_run_or_one_unit():
    from oval.mixtures.driver import _tasks

    def unit(index: int, run: str, start: int | None) -> dict:
        return {"index": index, "run": run, **({"compacted": {"start": start}} if start is not None else {})}

    units = [unit(0, "a", 0), unit(1, "a", 90), unit(2, "a", 100), unit(3, "a", 250), unit(4, "b", None),
             unit(5, "b", None), unit(6, "c", 0), unit(7, "c", 40)]  # fmt: skip
    tasks = _tasks(units, {"a": [0, 100, 200], "c": [0, 100]})
    assert [[u["index"] for u in t] for t in tasks] == [[0, 1], [2], [3], [4], [5], [6, 7]]


def test_units_of_a_compacted_run_read_no_shard_file_and_a_changed_compaction_stops_them(
    compacted_copy, tmp_path, monkeypatch
):
    from oval.config import MixConfig
    from oval.mixtures import shard as shard_module
    from oval.mixtures.driver import _units

    units, _, _ = _units([str(compacted_copy)], 40)
    for unit in units:
        unit["prefix"] = ""

    def no_shard_file(*args, **kwargs):
        raise AssertionError("a shard file was read")

    monkeypatch.setattr(shard_module, "read_committed", no_shard_file)
    examples = shard_module.mix_units(units, MixConfig(), {}, str(tmp_path / "out"), "fp")
    assert examples == sum(
        json.loads(p.read_text())["stats"]["rows"] for p in (tmp_path / "out/_commits/examples").iterdir()
    )
    stale = [{**units[0], "compacted": {**units[0]["compacted"], "state": "0" * 64}}]
    with pytest.raises(FileNotFoundError, match="the compaction changed since `oval mix` planned this mixture"):
        shard_module.mix_units(stale, MixConfig(), {}, str(tmp_path / "out2"), "fp")
