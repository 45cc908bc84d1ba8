"""A fake pool source: synonyms and look-alike categories from the demo catalogue's knowledge."""

from __future__ import annotations

from typing import Any

from oval.adapters.base import ModelError, Pools
from oval.adapters.fake.vision import known_category
from oval.catalog import ALL_CATEGORIES


class FakePoolSource:
    def identity(self) -> dict[str, Any]:
        return {"kind": "fake-pools", "version": 1}

    def _pools(self, label: str) -> Pools | ModelError:
        category = known_category(label)
        if category is None:
            return Pools(hard_negatives=[], synonyms=[])
        prefix = label[: len(label) - len(category)]
        cat = ALL_CATEGORIES[category]
        return Pools(
            hard_negatives=[prefix + n for n in cat.hard_negatives],
            synonyms=[prefix + s for s in cat.synonyms],
        )

    def pools(self, labels: list[str]) -> list[Pools | ModelError]:
        return [self._pools(label) for label in labels]
