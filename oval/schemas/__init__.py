"""Table row models and their Arrow schemas."""

from oval.schemas.arrow import arrow_schema, to_table
from oval.schemas.golden import GoldenRow
from oval.schemas.tables import (
    AnnotationRow,
    DescriptionRow,
    ErrorRow,
    FrameRow,
    JudgmentRow,
    ObjectRow,
    PoolRow,
    ProposalRow,
)

TABLES = {
    "frames": FrameRow,
    "proposals": ProposalRow,
    "objects": ObjectRow,
    "descriptions": DescriptionRow,
    "judgments": JudgmentRow,
    "pools": PoolRow,
    "annotations": AnnotationRow,
    "errors": ErrorRow,
    "golden": GoldenRow,
}

__all__ = [
    "TABLES",
    "AnnotationRow",
    "DescriptionRow",
    "ErrorRow",
    "FrameRow",
    "GoldenRow",
    "JudgmentRow",
    "ObjectRow",
    "PoolRow",
    "ProposalRow",
    "arrow_schema",
    "to_table",
]
