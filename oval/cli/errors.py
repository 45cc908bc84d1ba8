"""The one way a command ends on an error a user can fix: one line on stderr, no traceback, exit 2."""

from __future__ import annotations

import os
from typing import NoReturn

import typer

from oval.paths import display_path


def describe(error: Exception | str) -> str:
    """The line for `error`: an OSError as `FILE: what went wrong`, not Python's `[Errno 2] ...: 'FILE'`."""
    if isinstance(error, OSError) and error.filename is not None and error.strerror:
        return f"{display_path(os.fsdecode(error.filename))}: {error.strerror.lower()}"
    return str(error)


def fail(error: Exception | str, code: int = 2) -> NoReturn:
    typer.echo(f"error: {describe(error)}", err=True)
    raise typer.Exit(code) from (error if isinstance(error, Exception) else None)


__all__ = ["describe", "fail"]
