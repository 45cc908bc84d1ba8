"""The one way a command ends on an error a user can fix: one line on stderr, no traceback, exit 2."""

from __future__ import annotations

from typing import NoReturn

import typer


def fail(error: Exception | str, code: int = 2) -> NoReturn:
    typer.echo(f"error: {error}", err=True)
    raise typer.Exit(code) from (error if isinstance(error, Exception) else None)


__all__ = ["fail"]
