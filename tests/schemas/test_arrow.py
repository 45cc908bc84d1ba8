from typing import Literal

import pyarrow as pa
import pytest
from pydantic import BaseModel, Field

from oval.schemas import TABLES, AnnotationRow, arrow_schema, to_table


class _Row(BaseModel):
    name: str = Field(description="a name")
    count: int
    score: float | None = None
    tags: list[str]


def test_arrow_schema_maps_types_nullability_and_descriptions():
    schema = arrow_schema(_Row)
    assert schema.names == ["name", "count", "score", "tags"]
    assert schema.field("count").type == pa.int64() and not schema.field("count").nullable
    assert schema.field("score").type == pa.float64() and schema.field("score").nullable
    assert schema.field("tags").type == pa.list_(pa.string())
    assert schema.field("name").metadata == {b"description": b"a name"}


def test_to_table_orders_columns_by_model_and_enforces_types():
    table = to_table(_Row, [{"tags": ["a"], "count": 2, "name": "x"}])
    assert table.column_names == ["name", "count", "score", "tags"]
    assert table.to_pylist() == [{"name": "x", "count": 2, "score": None, "tags": ["a"]}]
    with pytest.raises((pa.ArrowInvalid, pa.ArrowTypeError)):
        to_table(_Row, [{"name": "x", "count": "not a number", "tags": []}])


def test_annotations_have_the_documented_columns():
    required = {
        "dataset",
        "image_id",
        "object_id",
        "proposer",
        "anchor_x",
        "anchor_y",
        "label",
        "description",
        "verdict",
        "reason",
    }
    assert required <= set(arrow_schema(AnnotationRow).names)
    assert "mask_rle" not in arrow_schema(AnnotationRow).names  # masks never leave the pipeline
    assert all(info.description for model in TABLES.values() for info in model.model_fields.values())


class _Verdict(BaseModel):
    verdict: Literal["accept", "reject"]
    vote: Literal["accept", "reject"] | None = None


def test_to_table_refuses_unknown_and_missing_columns_and_bad_literals():
    from oval.schemas.arrow import RowError

    with pytest.raises(RowError, match=r"_Row row 1: unknown column\(s\) \['colour'\]"):
        to_table(_Row, [{"name": "x", "count": 1, "tags": []}, {"name": "y", "count": 2, "tags": [], "colour": "red"}])
    with pytest.raises(RowError, match=r"_Row row 0: missing column\(s\) \['count'\]"):
        to_table(_Row, [{"name": "x", "tags": []}])
    with pytest.raises(RowError, match=r"_Verdict row 1: verdict='maybe' is not one of 'accept', 'reject'"):
        to_table(_Verdict, [{"verdict": "accept"}, {"verdict": "maybe"}])
    with pytest.raises(RowError, match="vote='skip'"):
        to_table(_Verdict, [{"verdict": "accept", "vote": "skip"}])
    assert to_table(_Verdict, [{"verdict": "reject", "vote": None}]).num_rows == 1
