"""Content-derived, stable ids and seeds: a rerun gives the same ids, and golden sets join on them."""

from __future__ import annotations

import hashlib

import numpy as np


def stable_hash(*parts: object, length: int = 16) -> str:
    """Hex digest of the parts' reprs joined by a separator that cannot occur in them."""
    joined = "\x1f".join(str(p) for p in parts)
    return hashlib.blake2b(joined.encode(), digest_size=length // 2 if length <= 128 else 64).hexdigest()


def image_id(dataset: str, rel_path: str) -> str:
    return stable_hash("image", dataset, rel_path)


def object_id(image_id_: str, proposer: str, rank: int) -> str:
    return stable_hash("object", image_id_, proposer, rank)


def rng_for(*parts: object) -> np.random.Generator:
    """A generator seeded only by its arguments, so results never depend on scheduling or process."""
    seed = int(stable_hash("rng", *parts, length=16), 16)
    return np.random.default_rng(seed)


def unit_float(*parts: object) -> float:
    """A deterministic number in [0, 1) derived from the parts."""
    return int(stable_hash("unit", *parts, length=16), 16) / float(1 << 64)
