"""How OVAL's typer apps are made: one place for what every command group shares.

In its rich help, typer keeps a docstring's line breaks in a group's list of commands, so a summary that
spans two source lines broke mid-sentence there. Each command's summary is its docstring's first paragraph
on one line, which rich then wraps to the terminal.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import typer


def summary(doc: str | None) -> str | None:
    """A docstring's first paragraph as one line."""
    return " ".join(inspect.cleandoc(doc).split("\n\n")[0].split()) if doc else None


class CommandGroup(typer.Typer):
    def command(self, *args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
        register = super().command

        def decorator(f: Callable[..., Any]) -> Callable[..., Any]:
            given = kwargs.get("short_help") is not None
            return register(*args, **(kwargs if given else {**kwargs, "short_help": summary(f.__doc__)}))(f)

        return decorator


def command_group(help: str, **options: Any) -> typer.Typer:
    """A typer app for a group of commands; with no command, it prints its help."""
    return CommandGroup(help=help, no_args_is_help=True, **options)


__all__ = ["command_group", "summary"]
