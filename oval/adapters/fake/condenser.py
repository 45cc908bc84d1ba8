"""A fake condenser: pulls colour, category, size and place out of a long description, as text only."""

from __future__ import annotations

import re
from typing import Any

from oval.adapters.base import Condensed, ModelError
from oval.adapters.fake.vision import COLOUR_NAMES

_COLOURS = "|".join(sorted((re.escape(c) for c in COLOUR_NAMES), key=len, reverse=True))
_PATTERN = re.compile(
    rf"shows an? (?P<size>[\w-]+) (?P<colour>{_COLOURS}) (?P<noun>[a-z ]+?)\."
    r".*?in the (?P<place>[a-z ]+) of the image",
    re.DOTALL,
)


class FakeCondenser:
    def identity(self) -> dict[str, Any]:
        return {"kind": "fake-condenser", "version": 1}

    def _condense(self, text: str) -> Condensed | ModelError:
        m = _PATTERN.search(text)
        if m is None:
            return ModelError("parse", f"no object found in description {text[:80]!r}")
        label = f"{m['colour']} {m['noun']}"
        return Condensed(label=label, description=f"A {m['size']} {label} in the {m['place']} of the image.")

    def condense(self, texts: list[str]) -> list[Condensed | ModelError]:
        return [self._condense(t) for t in texts]
