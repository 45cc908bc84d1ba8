"""Option help taken from the config models, so a flag and its config key are described in one wording."""

from __future__ import annotations

from pydantic import BaseModel


def described(model: type[BaseModel], field: str, more: str = "") -> str:
    """The description of `model.field` (as the generated configuration reference shows it), plus what only
    the command line adds (its default, repeatability)."""
    description = model.model_fields[field].description
    if not description:
        raise ValueError(f"{model.__name__}.{field} has no description to use as help")
    return f"{description} {more}".strip()


__all__ = ["described"]
