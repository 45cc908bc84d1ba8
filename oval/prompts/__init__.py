"""Prompt templates as text files; each is identified by the hash of its text, which enters fingerprints.

Editing a prompt file changes its hash, so the stage that uses it (and what follows) is recomputed.
"""

from __future__ import annotations

import hashlib
from functools import cache
from importlib import resources


@cache
def prompt(name: str) -> str:
    path = resources.files("oval.prompts").joinpath(f"{name}.txt")
    if not path.is_file():
        raise FileNotFoundError(f"oval/prompts/{name}.txt: no such prompt")
    return path.read_text(encoding="utf-8")


def prompt_hash(name: str) -> str:
    return hashlib.sha256(prompt(name).encode()).hexdigest()[:16]


def render(name: str, **values: object) -> str:
    return prompt(name).format(**values).strip()


__all__ = ["prompt", "prompt_hash", "render"]
