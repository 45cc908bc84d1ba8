import numpy as np

from oval.adapters.base import Condensed, ModelError
from oval.adapters.fake import FakeCaptioner, FakeCondenser
from oval.config import DescribeConfig
from oval.masks import encode_rle
from oval.stages import DescribeStage
from oval.stages.describe import check_condensed
from tests.stages.helpers import batch, make_stage


def _scene() -> tuple[np.ndarray, np.ndarray]:
    image = np.full((480, 640, 3), (215, 200, 165), np.uint8)  # beige wall
    mask = np.zeros((480, 640), bool)
    mask[380:440, 100:200] = True
    image[mask] = (200, 40, 40)
    return image, mask


def test_caption_describes_the_colour_and_place_of_the_masked_region():
    image, mask = _scene()
    (text,) = FakeCaptioner(category_error_rate=0, colour_error_rate=0).describe(image, [mask])
    assert " red " in text and "lower left" in text


def test_condensed_output_validates_against_its_schema():
    image, mask = _scene()
    (text,) = FakeCaptioner(0, 0).describe(image, [mask])
    (condensed,) = FakeCondenser().condense([text])
    assert isinstance(condensed, Condensed)
    assert Condensed.model_validate_json(condensed.model_dump_json()) == condensed
    assert condensed.label.startswith("red ") and condensed.description.endswith("of the image.")


def test_unparseable_text_is_a_parse_error_not_a_label():
    (result,) = FakeCondenser().condense(["I cannot see anything."])
    assert isinstance(result, ModelError) and result.kind == "parse"


def test_repetitive_or_overlong_labels_are_rejected():
    cfg = DescribeConfig(max_label_words=4)
    assert isinstance(check_condensed(Condensed(label="chair chair chair", description="A chair."), cfg), ModelError)
    assert isinstance(check_condensed(Condensed(label="a b c d e", description="Words."), cfg), ModelError)
    assert check_condensed(Condensed(label="Red\x00 Chair", description="A red chair."), cfg) == (
        "red chair",
        "A red chair.",
    )


def test_describe_stage_writes_one_row_per_object():
    image, mask = _scene()
    b = batch([image])
    iid = b.frames[0]["image_id"]
    proposals = [{"image_id": iid, "object_id": "o1", "mask_rle": encode_rle(mask), "height": 480, "width": 640}]
    b.tables = batch([image], proposals=proposals).tables
    result = make_stage(
        DescribeStage, fake={"caption_category_error_rate": 0, "caption_colour_error_rate": 0}
    ).process(b)
    (row,) = result.rows
    assert row["object_id"] == "o1" and row["label"].startswith("red ") and "red" in row["long_description"]


def _described(**overrides):
    image, mask = _scene()
    iid = batch([image]).frames[0]["image_id"]
    proposals = [{"image_id": iid, "object_id": "o1", "mask_rle": encode_rle(mask), "height": 480, "width": 640}]
    b = batch([image], proposals=proposals)
    return make_stage(DescribeStage, **overrides).process(b)


def test_malformed_answers_are_asked_again_then_recorded_never_labeled():
    clean = _described()
    for kind in ("captioner", "condenser"):
        faults = {"fault_kinds": [kind], "malformed_output_rate": 1.0}  # every first answer is malformed
        assert _described(fake=faults).rows == clean.rows  # the second answer is fine and is used
        once = _described(fake=faults, describe={"max_asks": 1})
        assert once.rows == []
        (error,) = once.errors
        assert error["error_kind"] == "parse" and error["attempts"] == 1 and "asked 1 times" in error["message"]
        assert ("empty caption" if kind == "captioner" else "repetitive") in error["message"]


def test_a_corrupt_mask_fails_its_object_only():
    image, mask = _scene()
    b = batch([image])
    iid = b.frames[0]["image_id"]
    good = {"image_id": iid, "object_id": "o1", "mask_rle": encode_rle(mask), "height": 480, "width": 640}
    bad = {**good, "object_id": "o2", "mask_rle": encode_rle(mask[:, :320])}  # runs of a 480x320 mask
    b.tables = batch([image], proposals=[good, bad]).tables
    result = make_stage(DescribeStage).process(b)
    assert [row["object_id"] for row in result.rows] == ["o1"]
    (error,) = result.errors
    assert (error["record_id"], error["error_kind"]) == ("o2", "corrupt_mask")
    assert error["message"] == "proposals row o2: RLE runs cover 153600 pixels, not the 480x640 mask's"
