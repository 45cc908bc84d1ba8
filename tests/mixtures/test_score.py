"""ADD scored as the paper scores it: anchors inside ground-truth instances, labels equal to their category."""

import pytest

from oval.datasets.truth import open_truth
from oval.ids import image_id
from oval.mixtures.score import score_examples
from tests.datasets.test_truth import COCO_IMAGE, coco_instances


def _example(eid: str, image: str, subtask: str = "empty", dataset: str = "coco") -> dict:
    return {
        "example_id": eid,
        "dataset": dataset,
        "image_id": image,
        "task": "add",
        "subtask": subtask,
        "context": [],
        "truth": [],
    }


def _add(label: str, px: int, py: int) -> dict:
    # 0-1000 coordinates of pixel (px, py) of the 640x480 fixture image
    return {"op": "add", "label": label, "point": [round((px + 0.5) * 1000 / 640), round((py + 0.5) * 1000 / 480)]}


# The fixture image holds a chair, a dining table, a cup standing on the table and a bottle (and a crowd,
# which is no instance). The answer below, worked out by hand:
#   "chairs" on the chair         -> chair matched, label right after normalisation (plural s)
#   "cup" on the cup, on the table -> both contain it; the cup is taken (its category equals the label)
#   "table" on the table           -> table matched, label wrong ('dining table'; no synonyms)
#   "chairs" 2 px from the first  -> the chair is taken: no match; a repetition (loop)
#   "person" in the crowd          -> no instance
# 4 instances: R_pos = 3/4, R_obj = 2/4; 5 objects predicted on 1 example; 1 loop.
ANSWER = [
    _add("chairs", 150, 200),
    _add("cup", 360, 260),
    _add("table", 450, 350),
    _add("chairs", 152, 201),
    _add("person", 20, 20),
]


@pytest.fixture
def coco(tmp_path):
    coco_instances(tmp_path / "annotations" / "instances_train2017.json")
    return open_truth("coco", str(tmp_path))


def test_add_on_ground_truth_by_hand(coco):
    examples = [
        _example("e1", COCO_IMAGE),
        _example("e2", COCO_IMAGE, subtask="crop"),  # partial context: not the paper's ADD numbers
        _example("e3", image_id("coco", "train2017/000000000999.jpg")),  # not annotated
        _example("e4", image_id("scannet", "scene0000_00"), dataset="scannet"),
    ]
    preds = {e["example_id"]: ANSWER for e in examples}
    add = score_examples(examples, preds, truth=coco)["add"]
    assert add["examples"] == 1 and add["instances"] == 4
    assert add["r_pos"] == 0.75 and add["r_obj"] == 0.5 and add["r_obj_synonyms"] is None
    assert add["loop_rate"] == 1.0 and add["objects_per_example"] == 5.0
    assert add["skipped_unannotated"] == 1 and add["skipped_other_dataset"] == 1


def test_synonyms_count_only_in_their_own_column(tmp_path):
    coco_instances(tmp_path / "lvis_v1_val.json", synonyms=True)
    truth = open_truth("coco", str(tmp_path), [str(tmp_path / "lvis_v1_val.json")])
    add = score_examples([_example("e1", COCO_IMAGE)], {"e1": ANSWER}, truth=truth)["add"]
    assert add["r_obj"] == 0.5 and add["r_obj_synonyms"] == 0.75  # 'table' is a synonym of dining_table


def test_a_prediction_matches_one_instance_and_an_instance_one_prediction(coco):
    # Two predictions on the table: the first takes it, the second finds it taken. A prediction on the
    # cup labelled 'dining table' takes the table (category first), leaving the cup for no one.
    answer = [_add("dining table", 360, 260), _add("cup", 361, 261)]
    add = score_examples([_example("e1", COCO_IMAGE)], {"e1": answer}, truth=coco)["add"]
    assert add["r_pos"] == 0.5 and add["r_obj"] == 0.5  # table (right label) and cup (right label)
    add = score_examples([_example("e1", COCO_IMAGE)], {"e1": [_add("lamp", 360, 260)] * 2}, truth=coco)["add"]
    assert add["r_pos"] == 0.5 and add["r_obj"] == 0.0  # the smallest instance first: cup, then table


def test_without_ground_truth_add_is_reported_against_pseudo_labels_apart(coco):
    result = score_examples([_example("e1", COCO_IMAGE)], {"e1": ANSWER})
    assert result["add"] is None
    assert set(result["add_pseudo"]) == {"empty", "partial"} and result["add_pseudo"]["empty"]["examples"] == 1
