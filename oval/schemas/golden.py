"""The golden set: human verdicts on a run's objects, the ground the judge is measured against."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class GoldenRow(BaseModel):
    """One judged object of a golden set (`golden.csv` or `golden.parquet` in the golden folder)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    object_id: str = Field(min_length=1, description="The object's id in the run it was sampled from.")
    image_id: str = Field(min_length=1, description="The image's id in that run.")
    image_path: str = Field(min_length=1, description="The upright image, relative to the golden folder.")
    width: int = Field(gt=0, description="Image width in pixels.")
    height: int = Field(gt=0, description="Image height in pixels.")
    marker: int = Field(ge=1, description="The number drawn next to the object's anchor in its overlay picture.")
    anchor_x: int = Field(ge=0, le=1000, description="Anchor x, integer 0-1000 image coordinates.")
    anchor_y: int = Field(ge=0, le=1000, description="Anchor y, integer 0-1000 image coordinates.")
    label: str = Field(min_length=1, description="The pseudo-label's noun phrase.")
    description: str = Field(description="The pseudo-label's short description.")
    proposer: Literal["sparse", "dense"] = Field(description="Proposal source of the object.")
    dataset: str = Field(min_length=1, description="Dataset of the image.")
    anchor_method: str | None = Field(default=None, description="interior or center, where known.")
    human_correct: bool | None = Field(
        default=None,
        description=(
            "The human's verdict: true only if the point, the noun phrase and the short description are all "
            "correct for the object at the anchor. Empty until judged."
        ),
    )
