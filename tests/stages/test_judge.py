import numpy as np

from oval.stages import JudgeStage, PoolsStage
from oval.stages.judge import near_duplicates
from tests.stages.helpers import batch, make_stage


def _objects(image_id: str, anchors: list[tuple[int, int, int, int]]) -> list[dict]:
    return [
        {
            "image_id": image_id,
            "object_id": f"o{i}",
            "anchor_px_x": px,
            "anchor_px_y": py,
            "anchor_x": ax,
            "anchor_y": ay,
        }
        for i, (px, py, ax, ay) in enumerate(anchors)
    ]


def test_near_duplicates_keep_the_higher_ranked_object():
    objs = _objects("img", [(0, 0, 100, 100), (0, 0, 110, 105), (0, 0, 500, 500), (0, 0, 102, 101)])
    labels = {"o0": "red chair", "o1": "red chair", "o2": "red chair", "o3": "blue cup"}
    assert near_duplicates(objs, labels, distance=25) == {"o1": "o0"}


def _scene():
    image = np.full((480, 640, 3), (215, 200, 165), np.uint8)
    image[370:440, 100:170] = (120, 75, 40)  # a brown 70 px square low in the frame: a box
    return image


def test_judge_accepts_a_label_the_pixels_support_and_rejects_a_wrong_colour():
    image = _scene()
    b = batch([image])
    iid = b.frames[0]["image_id"]
    objects = _objects(iid, [(135, 405, 211, 845), (135, 405, 211, 845), (135, 405, 212, 846)])
    descriptions = [
        {"object_id": "o0", "label": "brown box", "description": "A brown box."},
        {"object_id": "o1", "label": "blue box", "description": "A blue box."},
        {"object_id": "o2", "label": "brown box", "description": "A brown box."},
    ]
    b.tables = batch([image], objects=objects, descriptions=descriptions).tables
    result = make_stage(JudgeStage, fake={"judge_noise": 0}).process(b)
    verdicts = {r["object_id"]: (r["verdict"], r["reason"], r["suppressed"]) for r in result.rows}
    assert verdicts["o0"][0] == "accept"
    assert verdicts["o1"][0] == "reject" and "brown" in verdicts["o1"][1]
    assert verdicts["o2"] == ("reject", "near-duplicate of o0", True)


def test_pools_exclude_the_label_and_are_deterministic():
    descriptions = [
        {"object_id": f"o{i}", "label": label, "description": "x"}
        for i, label in enumerate(["red chair", "blue cup", "white plate", "gray sofa", "black television"])
    ]
    judgments = [{"object_id": d["object_id"], "verdict": "accept"} for d in descriptions]
    stage = make_stage(PoolsStage)
    first = stage.process(batch([], descriptions=descriptions, judgments=judgments)).rows
    second = stage.process(batch([], descriptions=descriptions, judgments=judgments)).rows
    assert first == second
    chair = first[0]
    assert chair["synonyms"] == ["red seat"] and chair["hard_negatives"] == ["red stool", "red bench"]
    assert len(chair["distractors"]) == 3 and "red chair" not in chair["distractors"]


def test_the_judge_declares_its_shard_counters_from_all_rows():
    stage = make_stage(JudgeStage)
    rows = [
        {"object_id": "a", "verdict": "accept", "reason": "a chair at the point", "suppressed": False},
        {"object_id": "b", "verdict": "reject", "reason": "a duplicate of a", "suppressed": True},
        {"object_id": "c", "verdict": "reject", "reason": "clutter on the floor", "suppressed": False},
    ]
    assert stage.shard_stats(rows) == {"objects": 3, "accept": 1, "reject": 2, "skip": 0, "suppressed": 1}
