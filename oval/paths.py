"""Paths taken from files OVAL did not write (golden tables, manifests) must stay inside their root."""

from __future__ import annotations

import os
from typing import Any


def filesystem_for(uri: str) -> tuple[Any, str]:
    """The pyarrow filesystem and path for a local path or a URI (s3://, gs://, file://, ...)."""
    import pyarrow.fs as pafs

    if "://" in uri:
        return pafs.FileSystem.from_uri(uri)
    return pafs.LocalFileSystem(), os.path.abspath(uri)


def display_path(path: str) -> str:
    """`path` as a person would type it here: relative when it lies under the working directory."""
    if "://" in path:
        return path
    here = os.getcwd()
    full = os.path.abspath(path)
    return os.path.relpath(full, here) if full == here or full.startswith(here + os.sep) else full


class UnsafePath(ValueError):
    """A relative path from a table or index that is absolute or escapes its root."""


def resolve_inside(root: str, rel: str, what: str = "path") -> str:
    """`root/rel` as a real path, or UnsafePath if `rel` is absolute, has '..', or a symlink leads outside."""
    if not rel or os.path.isabs(rel) or rel.startswith(("/", "\\")) or "\\" in rel:
        raise UnsafePath(f"{what} {rel!r} must be a relative POSIX path inside {root}")
    if ".." in rel.split("/"):
        raise UnsafePath(f"{what} {rel!r} must not contain '..'")
    base = os.path.realpath(root)
    full = os.path.realpath(os.path.join(base, rel))
    if os.path.commonpath([base, full]) != base:
        raise UnsafePath(f"{what} {rel!r} resolves outside {root} (through a symlink)")
    return full


__all__ = ["UnsafePath", "display_path", "filesystem_for", "resolve_inside"]
