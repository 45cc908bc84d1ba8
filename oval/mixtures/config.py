"""The recipe of a mixture (paper: section "Training tasks", appendix "Training configuration")."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MixConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = Field(default=0, description="Mixture seed; every random choice derives from it and the image id.")
    add_share: float = Field(default=0.7, ge=0, le=1, description="Share of ADD examples (the rest are EDIT-REMOVE).")
    add_partial_share: float = Field(
        default=0.5, ge=0, le=1, description="Share of ADD examples with a partial map as context (else empty)."
    )
    partial_crop_share: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="Share of partial contexts made by a spatial crop (else a random subsample).",
    )
    noop_share: float = Field(
        default=0.4, ge=0, le=1, description="Share of EDIT-REMOVE examples that are no-ops with an empty target."
    )
    q_min: float = Field(
        default=0.05, ge=0, le=1, description="Per-object corruption probability q ~ U[q_min, q_max]."
    )
    q_max: float = Field(default=0.20, ge=0, le=1, description="Upper end of the per-example corruption probability.")
    jitter: float = Field(
        default=0.01, ge=0, le=1, description="No-op jitter of kept objects, at most this share of the frame."
    )
    edit_displacement: tuple[float, float] = Field(
        default=(0.015, 0.10), description="Displacement range of a position edit, as shares of the frame."
    )
    remove_displacement: float = Field(
        default=0.30, gt=0, le=1, description="Smallest displacement of an entry moved so far it must be removed."
    )
    descriptions: bool = Field(default=True, description="Ablation: include short descriptions in the map.")
    order: Literal["spatial", "random"] = Field(
        default="spatial", description="Ablation: serialize the map in spatial order or in random order."
    )
    quantize: int | None = Field(
        default=None, ge=2, description="Ablation: coordinates as integers 0..quantize-1 instead of 0-1000."
    )
    add_only: bool = Field(default=False, description="Ablation: ADD examples only.")
    weighting: Literal["default", "sqrt", "uniform"] = Field(
        default="default", description="Dataset weighting: proportional, square-root, or uniform."
    )
    upsample_cap: float = Field(
        default=3.0,
        ge=1,
        description="Most times an image of a small dataset is repeated by sqrt or uniform weighting.",
    )

    @model_validator(mode="after")
    def _ranges(self) -> MixConfig:
        lo, hi = self.edit_displacement
        if not (self.q_min <= self.q_max and self.jitter < lo <= hi < self.remove_displacement):
            raise ValueError(
                "need q_min <= q_max and jitter < edit_displacement[0] <= edit_displacement[1] < remove_displacement "
                "(the perturbation ranges must be disjoint)"
            )
        return self


__all__ = ["MixConfig"]
