"""The judge ablation through the CLI, on the demo golden set: variants, their cache, the real judge."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from oval.cli.main import app

runner = CliRunner()


def _ablation(golden, variants):
    result = runner.invoke(app, ["report", "judge-ablation", "--golden", str(golden), "--variants", variants])
    assert result.exit_code == 0, result.output
    report = json.loads((golden / "reports" / "judge-ablation.json").read_text())
    return result.output, {row["variant"]: row for row in report["variants"]}


def test_the_deployed_variant_reproduces_the_runs_verdicts_and_variants_differ(golden, demo_run, tmp_path):
    output, rows = _ablation(golden, "deployed,base,plain")
    assert "3 variant(s) computed, 0 from cache" in output
    runner.invoke(app, ["report", "golden", str(demo_run), "--golden", str(golden), "--out", str(tmp_path)])
    overall = json.loads((tmp_path / "golden.json").read_text())["overall"]
    # Re-judging the golden images with the run's own judge config gives the run's verdicts exactly.
    for key in ("balanced_accuracy", "recall_bad", "recall_good", "kappa", "agreement", "mcc", "n"):
        assert rows["deployed"][key] == pytest.approx(overall[key]), key
    assert rows["base"]["balanced_accuracy"] != rows["deployed"]["balanced_accuracy"]
    assert rows["plain"]["recall_bad"] != rows["base"]["recall_bad"]
    # Each variant's difference from base is tested, paired over the same golden images.
    assert "vs_base" not in rows["base"]
    for name in ("deployed", "plain"):
        diff = rows[name]["vs_base"]["balanced_accuracy"]
        assert diff["difference"] == pytest.approx(rows[name]["balanced_accuracy"] - rows["base"]["balanced_accuracy"])
        lo, hi = diff["ci"]
        assert lo <= diff["difference"] <= hi and diff["significant"] == (lo > 0 or hi < 0)
    assert "balanced_accuracy vs base" in output and "paired bootstrap over images" in output


def test_variants_are_cached_by_fingerprint(golden):
    _ablation(golden, "deployed,base")
    output, _ = _ablation(golden, "deployed,base,abstain")
    assert "1 variant(s) computed, 2 from cache" in output
    output, rows = _ablation(golden, "abstain")
    assert "0 variant(s) computed, 1 from cache" in output
    assert rows["abstain"]["coverage"] < 1.0  # abstentions are coverage, not a third class


def test_an_unknown_variant_is_named(golden):
    result = runner.invoke(app, ["report", "judge-ablation", "--golden", str(golden), "--variants", "nope"])
    assert result.exit_code == 2 and "unknown judge variant 'nope'" in result.output


def test_the_ablation_runs_the_real_judge_and_never_hides_failed_objects(golden, tmp_path):
    """`--adapters real` sends every variant's requests to the configured judge (here the loopback
    OpenAI-compatible server); objects it cannot judge make the report incomplete (exit 1, not cached), and
    the next run with a healthy server retries them."""
    import yaml

    from tests.adapters.loopback import Loopback, chat_answer, text_of

    state = {"healthy": False}

    def answer(path, req, headers):
        if not state["healthy"] and "lamp" in text_of(req):  # every object labelled '... lamp' is refused
            return 400, {"error": "request rejected by the test server"}
        return chat_answer(json.dumps({"reason": "the label names what is at the point", "verdict": "accept"}))

    folder = tmp_path / "golden"
    shutil.copytree(golden, folder, ignore=shutil.ignore_patterns("ablation", "reports"))
    from oval.reports.golden import load_golden

    lamps = sum("lamp" in r.label for r in load_golden(str(folder)))
    assert lamps > 0
    with Loopback(answer) as server:
        (tmp_path / "models.yaml").write_text(
            yaml.safe_dump({"judge": {"base_url": server.url + "/v1", "model": "qwen3-vl", "max_concurrency": 8}})
        )
        args = ["report", "judge-ablation", "--golden", str(folder), "--variants", "base,plain"]
        args += ["--adapters", "real", "--models-config", str(tmp_path / "models.yaml")]
        first = runner.invoke(app, args)
        assert first.exit_code == 1, first.output
        assert (
            f"INCOMPLETE: the judge failed on some objects (base: {lamps} object(s); plain: {lamps} object(s))"
            in first.output
        )
        report = json.loads((folder / "reports" / "judge-ablation.json").read_text())
        assert report["failed"] == {"base": {"model": lamps}, "plain": {"model": lamps}}
        assert (folder / "reports" / "judge-ablation.md").read_text().startswith("> **INCOMPLETE")
        assert not list((folder / "ablation").glob("*.parquet"))  # nothing incomplete is cached
        state["healthy"] = True
        second = runner.invoke(app, args)
        assert second.exit_code == 0, second.output
        assert "2 variant(s) computed, 0 from cache" in second.output
        paths = {p for p, _, _ in server.requests}
    assert paths == {"/v1/chat/completions"}
    rows = json.loads((folder / "reports" / "judge-ablation.json").read_text())["variants"]
    assert {r["variant"] for r in rows} == {"base", "plain"} and all(r["recall_good"] == 1.0 for r in rows)
    # Cached by the judge's identity: the fake judge's cache is a different file.
    fake = runner.invoke(app, ["report", "judge-ablation", "--golden", str(folder), "--variants", "base"])
    assert fake.exit_code == 0 and "1 variant(s) computed, 0 from cache" in fake.output


def test_each_row_flips_one_choice_off_the_papers_base():
    """Paper, appendix "Quality Check": "flipping one choice at a time off a base configuration"; the base
    has no near-duplicate suppression (it belongs to the deployed combination)."""
    from oval.ablation.variants import VARIANTS, variant_config

    base = variant_config("base").model_dump()
    assert base["dedup"] is False and base["query_mode"] == "per_object" and base["image"] == "annotated"
    for name in VARIANTS:
        if name in ("base", "deployed"):
            continue
        changed = {k for k, v in variant_config(name).model_dump().items() if v != base[k]}
        assert len(changed) == 1, (name, changed)
    deployed = variant_config("deployed")
    assert deployed.dedup and deployed.image == "plain" and deployed.reasoning == "first" and deployed.pixel_grounding


def _schema_answer(schema: dict) -> dict:
    """An answer that fits a verdict schema (per object, or a batch of numbered verdicts)."""
    props = schema["properties"]
    if "verdicts" in props:
        item = schema["$defs"]["Item"]
        n = props["verdicts"]["minItems"]
        return {"verdicts": [{**_schema_answer(item), "index": i} for i in range(1, n + 1)]}
    answer = {"verdict": "accept"}
    if "reason" in props:
        answer["reason"] = "the label names the chair that is visible at the point"
    return answer


# What each row's switch names, and so the only parts of the traffic it may change (paper, appendix
# "Quality Check": "each row flips one design choice off the base configuration").
WIRE_CHANGES = {
    "batch": {"calls", "image", "text", "schema"},  # one call per image: all points drawn, numbered
    "plain": {"image", "text"},  # no dot drawn, and the prompt no longer points at one
    "reason-none": {"text", "schema"},
    "reason-first": {"text", "schema"},
    "abstain": {"text", "schema"},
    "zoom-0.25": {"image"},
    "zoom-0.50": {"image"},
    "super-resolution": {"image"},
    "pixel-grounding": {"text"},
    "votes-5": {"calls", "sampling"},
}


def test_every_row_changes_on_the_wire_exactly_what_its_switch_names(golden, tmp_path):
    """`oval report judge-ablation --adapters real`, one variant at a time against the loopback server, on
    the same objects: each variant's captured requests differ from base's in exactly its part."""
    import csv
    import hashlib
    from collections import Counter

    import yaml

    from oval.ablation.variants import VARIANTS
    from oval.reports.golden import pixel_of
    from tests.adapters.loopback import Loopback, chat_answer, image_of, text_of

    folder = tmp_path / "golden"
    shutil.copytree(golden, folder, ignore=shutil.ignore_patterns("ablation", "reports"))
    with open(folder / "golden.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    first = rows[0]["image_id"]
    kept = [r for r in rows if r["image_id"] == first]
    with open(folder / "golden.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(kept)

    def answer(path, req, headers):
        return chat_answer(json.dumps(_schema_answer(req["response_format"]["json_schema"]["schema"])))

    traffic = {}
    with Loopback(answer) as server:
        (tmp_path / "models.yaml").write_text(
            yaml.safe_dump({"judge": {"base_url": server.url + "/v1", "model": "qwen3-vl", "max_concurrency": 8}})
        )
        for name in ["base", *WIRE_CHANGES]:
            before = len(server.requests)
            args = ["report", "judge-ablation", "--golden", str(folder), "--variants", name, "--adapters", "real"]
            result = runner.invoke(app, [*args, "--models-config", str(tmp_path / "models.yaml")])
            assert result.exit_code == 0, result.output
            traffic[name] = [req for _, req, _ in server.requests[before:]]
    assert set(WIRE_CHANGES) | {"base", "deployed"} == set(VARIANTS)

    def parts(requests: list[dict]) -> dict:
        def image_digest(req):
            url = next(p for p in req["messages"][-1]["content"] if p.get("type") == "image_url")["image_url"]["url"]
            return hashlib.sha256(url.encode()).hexdigest()

        return {
            "calls": len(requests),
            "image": Counter(image_digest(r) for r in requests),
            "text": Counter(text_of(r) for r in requests),
            "schema": {json.dumps(r["response_format"], sort_keys=True) for r in requests},
            "sampling": {(r["temperature"], r["max_tokens"]) for r in requests},
        }

    base = parts(traffic["base"])
    assert base["calls"] == len(kept)
    for name, expected in WIRE_CHANGES.items():
        got = parts(traffic[name])
        if name == "votes-5":  # the same requests, each sent five times
            assert got["calls"] == 5 * base["calls"]
            assert got["image"] == Counter({k: 5 * v for k, v in base["image"].items()})
            got = {**got, "image": base["image"], "text": base["text"]}
        changed = {part for part in base if got[part] != base[part]}
        assert changed == expected, (name, changed)

    # Super-resolution upscales the whole image although zoom is off; pixel grounding names real pixels.
    (_, plain_pixels), (_, sr_pixels) = image_of(traffic["base"][0]), image_of(traffic["super-resolution"][0])
    assert plain_pixels.shape[:2] == (480, 640) and sr_pixels.shape[:2] == (960, 1280)
    texts = " ".join(text_of(r) for r in traffic["pixel-grounding"])
    for row in kept:
        px, py = pixel_of(int(row["anchor_x"]), 640), pixel_of(int(row["anchor_y"]), 480)
        assert f"pixel ({px}, {py}) of this 640x480 image" in texts
