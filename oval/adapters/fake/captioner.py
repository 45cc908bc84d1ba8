"""A fake mask-conditioned captioner: describes the colour, size, outline and place of the masked region.

It names the best-fitting catalogue category, except for a deterministic share of regions where it picks
the runner-up or a wrong colour, as a real captioner sometimes does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from oval.adapters.base import Captioner, ModelError
from oval.adapters.fake.vision import COLOUR_NAMES, category_scores, features
from oval.ids import stable_hash, unit_float
from oval.masks import MaskLike, box_mask, full_mask

_OUTLINE = {"rect": "rectangular", "circle": "round", "ellipse": "oval", "irregular": "irregular"}


class FakeCaptioner(Captioner):
    def __init__(self, category_error_rate: float = 0.12, colour_error_rate: float = 0.06) -> None:
        self.category_error_rate = category_error_rate
        self.colour_error_rate = colour_error_rate

    def identity(self) -> dict[str, Any]:
        return {
            "kind": "fake-captioner",
            "version": 1,
            "category_error_rate": self.category_error_rate,
            "colour_error_rate": self.colour_error_rate,
        }

    def _caption(self, image: np.ndarray, mask: MaskLike) -> str | ModelError:
        box = box_mask(mask)
        if not box.crop.any():
            return ModelError("model", "empty mask: nothing to describe")
        f = features(image, box)  # over the box: a 12-megapixel frame's pass per object took most of a second
        key = stable_hash(np.packbits(full_mask(mask)).tobytes(), mask.shape)
        ranked = category_scores(f)
        category = ranked[1][1] if unit_float(key, "category") < self.category_error_rate else ranked[0][1]
        colour = f.colour
        if unit_float(key, "colour") < self.colour_error_rate:
            colour = COLOUR_NAMES[
                (COLOUR_NAMES.index(colour) + 1 + int(unit_float(key, "c2") * 14)) % len(COLOUR_NAMES)
            ]
        size = "large" if f.area_fraction > 0.06 else "small" if f.area_fraction < 0.005 else "medium-sized"
        article = "an" if size[0] in "aeiou" else "a"
        return (
            f"The masked region shows {article} {size} {colour} {category}. "
            f"It is {_OUTLINE[f.shape]} in outline, about {f.aspect:.1f} times as tall as it is wide, "
            f"and sits in the {f.position} of the image."
        )

    def describe(self, image: np.ndarray, masks: list[MaskLike]) -> list[str | ModelError]:
        return [self._caption(image, m) for m in masks]
