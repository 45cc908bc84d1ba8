"""The recipe, checked on thousands of examples built directly (no Ray, no run directory)."""

import json
import math
import re

import numpy as np
import pytest
from scipy import stats

from oval.config import MixConfig
from oval.ids import stable_hash
from oval.mixtures.build import build_example
from oval.mixtures.weighting import dataset_factors, repeats

N_IMAGES = 3000


def _object(iid: str, k: int, x: int, y: int, **fields: object) -> dict:
    """An annotations row of image `iid` at (x, y), with a 30-unit box; `fields` give label, pools, verdict."""
    return {
        "object_id": f"{iid}-{k}",
        "proposer": "sparse",
        "anchor_x": x,
        "anchor_y": y,
        "box_x0": x - 15,
        "box_y0": y - 15,
        "box_x1": x + 15,
        "box_y1": y + 15,
        **fields,
    }


def _image(i: int, rng: np.random.Generator) -> tuple[dict, list[dict]]:
    iid = stable_hash("img", i)
    objects = []
    for k in range(int(rng.integers(1, 16))):
        x, y = int(rng.integers(20, 980)), int(rng.integers(20, 980))
        verdict = "accept" if rng.random() < 0.7 else "reject"
        objects.append(
            _object(
                iid,
                k,
                x,
                y,
                label=f"thing{k % 5}",
                description=f"a thing {k}",
                verdict=verdict,
                synonyms=[f"object{k % 5}"],
                hard_negatives=[f"other{k % 3}"],
                distractors=["lamp", "door"],
            )
        )
    return {"image_id": iid, "dataset": "synthetic", "run": "r", "image_path": f"/data/{i}.png"}, objects


@pytest.fixture(scope="module")
def examples():
    rng = np.random.default_rng(7)
    images = [_image(i, rng) for i in range(N_IMAGES)]
    built = [build_example(image, objects, MixConfig(), 0) for image, objects in images]
    return [e for e in built if e is not None], images


def _within(k: int, n: int, p: float) -> bool:
    return abs(k / n - p) <= 3 * math.sqrt(p * (1 - p) / n)


def test_task_and_subtask_proportions_match_the_recipe(examples):
    exs, _ = examples
    add = [e for e in exs if e["task"] == "add"]
    fix = [e for e in exs if e["task"] == "edit_remove"]
    assert _within(len(add), len(exs), 0.7)
    eligible = [e for e in add if len(e["truth"]) >= 2]  # a partial map needs two objects
    partial = [e for e in eligible if e["subtask"] != "empty"]
    assert _within(len(partial), len(eligible), 0.5)
    assert all(e["subtask"] == "empty" for e in add if len(e["truth"]) < 2)
    noop = [e for e in fix if e["subtask"] == "noop"]
    assert _within(len(noop), len(fix), 0.4)
    corrupted = [e for e in fix if e["subtask"] != "noop"]
    for sub in ("edit", "remove", "mixed"):
        assert _within(sum(e["subtask"] == sub for e in corrupted), len(corrupted), 1 / 3), sub


def test_each_object_is_corrupted_independently_with_a_per_example_q(examples):
    exs, _ = examples
    fix = [e for e in exs if e["task"] == "edit_remove" and e["subtask"] != "noop"]
    qs = [e["q"] for e in fix]
    assert stats.kstest(qs, stats.uniform(loc=0.05, scale=0.15).cdf).pvalue > 0.01
    objects = [sum(c["corruption"] not in ("duplicate", "hallucination") for c in e["context"]) for e in fix]
    drawn = sum(e["drawn"] for e in fix)
    expected = sum(q * n for q, n in zip(qs, objects, strict=True))
    sd = math.sqrt(sum(q * (1 - q) * n for q, n in zip(qs, objects, strict=True)))
    assert abs(drawn - expected) <= 3 * sd
    # Not one decision per image: examples with several objects mostly have some corrupted and some kept.
    big = [e for e in fix if len(e["context"]) >= 10]
    partial = [e for e in big if 0 < sum(c["action"] != "keep" for c in e["context"]) < len(e["context"])]
    assert len(partial) / len(big) > 0.9


def test_displacement_ranges_are_disjoint(examples):
    exs, _ = examples
    entries = [c for e in exs if e["task"] == "edit_remove" for c in e["context"]]
    jitter = [c["displacement"] for c in entries if c["corruption"] == "none"]
    edit = [c["displacement"] for c in entries if c["corruption"] == "position"]
    far = [c["displacement"] for c in entries if c["corruption"] == "far"]
    assert jitter and edit and far
    assert max(jitter) <= 10 < 15 <= min(edit) and max(edit) <= 100 < 300 <= min(far)


def test_add_targets_never_repeat_the_context_and_no_ops_are_empty(examples):
    exs, _ = examples
    for e in exs:
        if e["task"] == "add":
            shown = {(c["label"], c["x"], c["y"]) for c in e["context"]}
            assert not any((t["label"], t["x"], t["y"]) in shown for t in e["target"])
            assert len(e["target"]) + len(e["context"]) == len(e["truth"])
        elif e["subtask"] == "noop":
            assert e["target"] == [] and e["answer"] == "[]"
            assert all(c["corruption"] == "none" for c in e["context"])


def test_the_map_is_sorted_after_corruption_and_ids_follow_the_order(examples):
    exs, _ = examples
    for e in exs:
        keys = [(c["y"], c["x"], c["label"]) for c in e["context"]]
        assert keys == sorted(keys) and [c["id"] for c in e["context"]] == list(range(1, len(keys) + 1))
        shown = json.loads(re.search(r"Scene map: (\[.*\])\n", e["prompt"]).group(1))
        assert [(s["id"], s["label"], s["point"]) for s in shown] == [
            (c["id"], c["label"], [c["x"], c["y"]]) for c in e["context"]
        ]


def test_the_target_restores_the_clean_map(examples):
    exs, images = examples
    accepted = {
        image["image_id"]: sorted(o["label"] for o in objs if o["verdict"] == "accept") for image, objs in images
    }
    for e in exs:
        if e["task"] != "edit_remove":
            continue
        ops = {op["id"]: op for op in e["target"]}
        kept = []
        for c in e["context"]:
            op = ops.get(c["id"])
            if op and op["op"] == "remove":
                continue
            label = op["label"] if op and op["label"] else c["label"]
            kept.append(label)
            if op and op["x"] is not None:
                assert (op["x"], op["y"]) == (c["clean_x"], c["clean_y"])
        # An entry moved 30% of the frame or more points at nothing there: it is removed, not moved back.
        lost = [c["clean_label"] for c in e["context"] if c["corruption"] == "far"]
        expected = list(accepted[e["image_id"]])
        for label in lost:
            expected.remove(label)
        assert sorted(kept) == expected


def test_examples_are_deterministic_and_seeded():
    rng = np.random.default_rng(1)
    image, objects = _image(5, rng)
    objects[0]["verdict"] = "accept"
    a = build_example(image, objects, MixConfig(), 0)
    assert a == build_example(image, objects, MixConfig(), 0)
    others = [build_example(image, objects, MixConfig(seed=s), 0)["prompt"] for s in range(1, 12)]
    assert any(p != a["prompt"] for p in others)


def test_ablation_switches_change_the_serialization():
    rng = np.random.default_rng(2)
    image, objects = _image(9, rng)
    for o in objects:
        o["verdict"] = "accept"
    plain = build_example(image, objects, MixConfig(descriptions=False, add_only=True, quantize=40), 0)
    assert plain["task"] == "add" and '"desc"' not in plain["prompt"] + plain["answer"]
    points = [p for op in json.loads(plain["answer"]) for p in op["point"]]
    assert points and all(0 <= p <= 39 for p in points)
    orders = set()
    for k in range(20):
        e = build_example(image, objects, MixConfig(order="random", add_share=0.0, noop_share=1.0), k)
        orders.add(tuple(c["label"] + str(c["clean_x"]) for c in e["context"]))
    assert len(orders) > 1


def test_dataset_weighting_with_capped_upsampling():
    counts = {"big": 9000, "small": 100}
    assert dataset_factors(counts, MixConfig()) == {"big": 1.0, "small": 1.0}
    sqrt = dataset_factors(counts, MixConfig(weighting="sqrt"))
    assert sqrt["small"] == 3.0 and sqrt["big"] < 1.0  # sqrt wants 9.1x for small: capped at 3
    uniform = dataset_factors(counts, MixConfig(weighting="uniform", upsample_cap=100))
    assert uniform["small"] * 100 == pytest.approx(uniform["big"] * 9000)
    uses = [repeats(stable_hash("i", k), 2.25, 0) for k in range(4000)]
    assert set(uses) == {2, 3} and abs(np.mean(uses) - 2.25) < 0.05


def test_forcing_raises_the_corruption_rate_as_its_rule_says_and_can_be_switched_off(examples):
    """A corrupted example whose draws hit nothing gets one corruption: E[n q + (1 - q)^n] per example of n
    objects, above the q the draws alone give. Without forcing, those examples are no-ops."""
    exs, images = examples
    fix = [e for e in exs if e["task"] == "edit_remove" and e["subtask"] != "noop"]
    objects = [sum(c["corruption"] not in ("duplicate", "hallucination") for c in e["context"]) for e in fix]
    corrupted = sum(sum(c["corruption"] != "none" for c in e["context"]) for e in fix)
    qs = [e["q"] for e in fix]
    implied = sum(q * n + (1 - q) ** n for q, n in zip(qs, objects, strict=True))
    sd = math.sqrt(sum(q * (1 - q) * n + (1 - q) ** n for q, n in zip(qs, objects, strict=True)))
    assert abs(corrupted - implied) <= 3 * sd
    assert implied > sum(q * n for q, n in zip(qs, objects, strict=True)) * 1.1  # forcing matters here
    assert sum(e["forced"] for e in fix) > 0
    unforced = [build_example(image, objs, MixConfig(force_corruption=False), 0) for image, objs in images[:600]]
    unforced = [e for e in unforced if e is not None and e["task"] == "edit_remove"]
    assert not any(e["forced"] for e in unforced)
    assert all(any(c["corruption"] != "none" for c in e["context"]) for e in unforced if e["subtask"] != "noop")


def _labelled_images(count: int) -> list[tuple[dict, list[dict]]]:
    """Images whose objects' wrong labels are real labels of the shard (and one that is no label at all)."""
    rng = np.random.default_rng(3)
    names = ["chair", "table", "lamp", "sofa", "plant"]
    images = []
    for i in range(count):
        iid = stable_hash("img", i)
        objects = []
        for k in range(int(rng.integers(2, 12))):
            label = names[int(rng.integers(len(names)))]
            x, y = int(rng.integers(20, 980)), int(rng.integers(20, 980))
            objects.append(
                _object(
                    iid,
                    k,
                    x,
                    y,
                    label=label,
                    description=f"A {label} seen as object {k} of image {i}.",
                    verdict="accept",
                    synonyms=[],
                    hard_negatives=[n for n in names if n != label][:2],
                    distractors=["spaceship"],  # no object has this label, so no description fits it
                )
            )
        images.append(({"image_id": iid, "dataset": "synthetic", "run": "r", "image_path": f"/d/{i}.png"}, objects))
    return images


def test_a_wrong_label_never_keeps_the_description_that_names_the_right_object():
    """A label edit carries a description that fits the wrong label (one a real object of that label has), so
    the text alone never undoes the edit; an object whose wrong labels have no such description gets another
    corruption instead."""
    from oval.mixtures.build import label_descriptions

    images = _labelled_images(800)

    shard = [o for _, objs in images for o in objs]
    descriptions = label_descriptions(shard)
    edits = []
    for image, objects in images:
        example = build_example(image, objects, MixConfig(), 0, descriptions)
        if example is not None and example["task"] == "edit_remove":
            edits += [e for e in example["context"] if e["corruption"] == "label"]
    assert len(edits) > 30
    clean = {(o["label"], o["description"]) for o in shard}
    for e in edits:
        assert e["label"] != e["clean_label"] and e["label"] != "spaceship"
        assert (e["clean_label"], e["description"]) not in clean  # not the description of the right object
        assert e["description"] in descriptions[e["label"]]  # a description some real object of that label has


def test_a_shard_built_at_once_equals_its_images_built_one_by_one(examples):
    """The columnar build of a whole source shard gives, row for row, what each image gives alone (with the
    shard's descriptions for label edits), in image order and then repeat order."""
    import pyarrow as pa

    from oval.mixtures.build import _objects_table, build_examples, label_descriptions

    _, images = examples
    images = images[:200]
    tables = [_objects_table(image["image_id"], objects) for image, objects in images]
    shard = pa.concat_tables(tables)
    descriptions = label_descriptions([o for _, objects in images for o in objects])
    refs = [{**image, "repeats": range(2)} for image, _ in images]
    together = build_examples(shard, refs, MixConfig(), descriptions).to_pylist()
    alone = [
        build_example(image, objects, MixConfig(), k, descriptions) for image, objects in images for k in range(2)
    ]
    assert together == [e for e in alone if e is not None]
    assert len(together) > 250 and len({e["example_id"] for e in together}) == len(together)


def test_labels_and_descriptions_with_quotes_and_newlines_stay_valid_json():
    rng = np.random.default_rng(4)
    image, objects = _image(11, rng)
    for k, o in enumerate(objects):
        o.update(verdict="accept", label=f'a "{k}" chair\\', description=f"line one\nline two\t{k} \u00fc")
    for k in range(10):
        e = build_example(image, objects, MixConfig(), k)
        shown = json.loads(re.search(r"Scene map: (\[.*\])\n", e["prompt"], re.S).group(1))
        assert [(s["id"], s["label"], s["desc"]) for s in shown] == [
            (c["id"], c["label"], c["description"]) for c in e["context"]
        ]
        assert [op["op"] for op in json.loads(e["answer"])] == [t["op"] for t in e["target"]]


def test_shards_built_together_keep_their_own_descriptions_for_label_edits():
    """`oval mix` builds a group of annotations shards in one call; each shard's label edits still take the
    descriptions of that shard alone, so the examples are those each shard gives on its own."""
    import pyarrow as pa

    from oval.mixtures.build import _objects_table, build_examples

    images = _labelled_images(300)
    shards = [images[:150], images[150:]]
    tables = [pa.concat_tables([_objects_table(i["image_id"], objs) for i, objs in shard]) for shard in shards]
    refs = [[{**image, "repeats": range(1)} for image, _ in shard] for shard in shards]
    alone = [row for t, r in zip(tables, refs, strict=True) for row in build_examples(t, r, MixConfig()).to_pylist()]
    groups = np.repeat([0, 1], [t.num_rows for t in tables])
    together = build_examples(pa.concat_tables(tables), refs[0] + refs[1], MixConfig(), groups=groups).to_pylist()
    assert together == alone
    edits = [c for e in together for c in e["context"] if c["corruption"] == "label"]
    assert len(edits) > 10
    # Without the groups, the second shard's edits could take the first shard's descriptions: they differ.
    mixed = build_examples(pa.concat_tables(tables), refs[0] + refs[1], MixConfig()).to_pylist()
    assert mixed != alone


def test_the_descriptions_a_label_edit_draws_on_are_each_groups_sorted_distinct_ones():
    """Label edits look up the distinct descriptions of accepted objects by (group, label), sorted as Python
    sorts them, from one Arrow sort of the accepted rows: the same lists `label_descriptions` gives each group
    alone, also for labels and descriptions beyond ASCII, empty or missing descriptions and rejected rows."""
    import pyarrow as pa

    from oval.mixtures.build import _Descriptions, label_descriptions

    rng = np.random.default_rng(3)
    labels = ["chair", "Chair", "chaise", "ｚ-bench", "é-lamp", "😀 mug", "z"]
    texts = ["a chair", "A chair", "à chair", "a chair\nby the wall", "", None, "😀", "ｚ", "z", 'a "quoted" one']
    rows = [
        {
            "label": labels[int(rng.integers(len(labels)))],
            "description": texts[int(rng.integers(len(texts)))],
            "verdict": "accept" if rng.random() < 0.7 else "reject",
            "group": int(rng.integers(3)),
        }
        for _ in range(600)
    ]
    table = pa.Table.from_pylist(rows).drop_columns(["group"])
    groups = np.array([r["group"] for r in rows])
    accept = np.array([r["verdict"] == "accept" for r in rows])
    lookup = _Descriptions(table, accept, groups)
    for g in range(3):
        expected = label_descriptions([r for r in rows if r["group"] == g])
        view = lookup.of(int(np.flatnonzero(groups == g)[0]))
        for label in [*labels, "not a label"]:
            assert view.get(label, []) == expected.get(label, []), (g, label)
        assert any(len(v) > 3 for v in expected.values())
    assert _Descriptions(table, accept, None).of(0)["chair"] == label_descriptions(rows)["chair"]
