"""Where OVAL's default folders live: under `$OVAL_HOME` when it is set, else under the current directory.

The defaults are `runs/<dataset>-<proposer>`, `data/demo`, `golden/demo`, `mixtures/demo` and
`configs/models.example.yaml`. With OVAL_HOME set (e.g. to the project folder), every command finds them
from any working directory; paths given on the command line are always the user's, relative to where the
command runs.
"""

from __future__ import annotations

import os

ENV = "OVAL_HOME"


def home() -> str:
    return os.environ.get(ENV) or os.curdir


def default_path(rel: str) -> str:
    """`rel` under OVAL_HOME when set; else `rel` itself (relative to the current directory, printed as is)."""
    base = os.environ.get(ENV)
    return os.path.join(base, rel) if base else rel


def missing_default(rel: str, what: str) -> str:
    """The error for a default that is not there, saying where it looked and what to pass instead."""
    where = os.environ.get(ENV)
    place = f"{ENV}={where}" if where else f"the current directory ({ENV} is not set)"
    return f"{default_path(rel)}: not found under {place}; pass {what}, or set {ENV} to the project folder"


__all__ = ["ENV", "default_path", "home", "missing_default"]
