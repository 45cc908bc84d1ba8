"""How often each image is used: dataset weighting with capped upsampling, decided per image by its id."""

from __future__ import annotations

import math

from oval.config import MixConfig
from oval.ids import unit_float


def dataset_factors(images: dict[str, int], cfg: MixConfig) -> dict[str, float]:
    """Expected uses per image, per dataset. The mixture keeps the total number of images as its size.

    default: every image once (datasets in proportion to their size); sqrt: datasets in proportion to the
    square root of their size; uniform: equal datasets. Small datasets are upsampled at most `upsample_cap`
    times, so a tiny dataset is never repeated into memorisation.
    """
    total = sum(images.values())
    if cfg.weighting == "default" or not total:
        return {d: 1.0 for d in images}
    weights = {d: math.sqrt(n) if cfg.weighting == "sqrt" else 1.0 for d, n in images.items() if n}
    norm = sum(weights.values())
    return {d: min(cfg.upsample_cap, total * weights[d] / norm / n) if n else 0.0 for d, n in images.items()}


def repeats(image_id: str, factor: float, seed: int) -> int:
    """floor(factor) uses, plus one more with probability frac(factor), drawn from the image id."""
    whole = math.floor(factor)
    if factor == whole:  # no draw can add a use (the default weighting): skip the hash
        return whole
    return whole + (1 if unit_float(seed, "repeat", image_id) < factor - whole else 0)


__all__ = ["dataset_factors", "repeats"]
