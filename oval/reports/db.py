"""DuckDB connections for reports: confined to the folders a report reads, configuration locked.

Report inputs (run folders, golden sets) come from elsewhere, so a report connection may read only the
folders it was opened for, loads no extensions, and cannot be reconfigured by any SQL that runs on it.
"""

from __future__ import annotations

import os

import duckdb


def report_connection(*folders: str) -> duckdb.DuckDBPyConnection:
    """A connection that may read only `folders`; a remote folder (s3://...) is read from the verified local
    copies in the cache, so the cache is allowed instead."""
    from oval.rundir.verify import cache_dir

    con = duckdb.connect()
    local = {cache_dir() if "://" in f else f for f in folders}
    allowed = sorted({os.path.realpath(f).rstrip("/") + "/" for f in local})
    con.execute("SET allowed_directories = ?", [allowed])
    con.execute("SET enable_external_access = false")
    con.execute("SET autoload_known_extensions = false")
    con.execute("SET lock_configuration = true")
    return con


__all__ = ["report_connection"]
