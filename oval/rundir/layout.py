"""Every name in a run directory, in one place: shard files, commit markers, failure records, the epoch.

```
R/run.json                          the run's config and fingerprints (`RunFile`)
R/summary.json                      the last `label`/`resume`'s summary (what `oval label --json` prints)
R/<table>/shard-00000.parquet       data: table folders hold only Parquet, so any Parquet reader can open them
R/errors/<stage>/shard-00000.parquet
R/_commits/<table>/shard-00000.json         the commit marker of (table, shard), written last
R/_commits/<table>/shard-00000.failed.json  a (stage, shard) that raised as a whole
R/_commits/epoch.json               the lock epoch: workers of an older driver may not commit
R/_commits/lease.json               on S3: the driver's lease (no flock there)
R/_commits/verified.json            the reports' cache of verified sha256 (size and mtime keyed)
R/_commits/_index/<table>.parquet   on S3: every marker of a table by its ETag, so a rerun reads none again
R/_commits/compacted.json           what `R/_compacted/` holds and the run state it was made from (`compact.py`)
R/_compacted/<table>/part-00000.parquet  a complete run's report tables, a few large files (`compact.py`)
R/_strays/...                       files found in a table folder that no marker named, moved aside
```
The leading underscore keeps `_commits`, `_compacted` and `_strays` out of pyarrow's dataset discovery and
Hive-style readers.
"""

from __future__ import annotations

import re

RUN_FILE = "run.json"
SUMMARY_FILE = "summary.json"
LOCK_FILE = ".lock"
COMMITS = "_commits"
STRAYS = "_strays"
EPOCH_FILE = f"{COMMITS}/epoch.json"
VERIFIED_FILE = f"{COMMITS}/verified.json"
INDEX = f"{COMMITS}/_index"
COMPACTED = "_compacted"
ERRORS = "errors"
COMPACTED_FILE = f"{COMMITS}/compacted.json"
LOGS = "logs"
REPORTS = "reports"

_SHARD = re.compile(r"shard-(\d{5,})\.")  # data files and markers; more than 99,999 shards get more digits
_MARKER = re.compile(r"shard-(\d{5,})\.json$")


def shard_name(shard_id: int) -> str:
    return f"shard-{shard_id:05d}"


def data_file(table: str, shard_id: int, ext: str = "parquet") -> str:
    return f"{table}/{shard_name(shard_id)}.{ext}"


def errors_file(stage: str, shard_id: int) -> str:
    return f"{ERRORS}/{stage}/{shard_name(shard_id)}.parquet"


def compacted_file(table: str, part: int) -> str:
    return f"{COMPACTED}/{table}/part-{part:05d}.parquet"


def marker_file(table: str, shard_id: int) -> str:
    return f"{COMMITS}/{table}/{shard_name(shard_id)}.json"


def failure_file(table: str, shard_id: int) -> str:
    return f"{COMMITS}/{table}/{shard_name(shard_id)}.failed.json"


def index_file(table: str) -> str:
    return f"{INDEX}/{table}.parquet"


def marker_shard(name: str) -> int | None:
    """The shard id of a marker's base name (`shard-00003.json` -> 3), None for anything else."""
    match = _MARKER.fullmatch(name)
    return int(match[1]) if match else None


def file_shard(name: str) -> int | None:
    """The shard id in a data file's base name (`shard-00003.parquet` -> 3), None for anything else."""
    match = _SHARD.match(name)
    return int(match[1]) if match else None


# Where an earlier OVAL kept its markers: beside the shards, e.g. `annotations/_shard-00003.done.json`.
_LEGACY = re.compile(r"_shard-(\d{5,})\.(done|failed)\.json$")


def legacy_marker(name: str) -> tuple[int, str] | None:
    """(shard id, 'done' or 'failed') of an old-layout marker's base name."""
    if not name.startswith("_"):  # every name of a run's folders is asked: 284k at paper scale, few match
        return None
    match = _LEGACY.fullmatch(name)
    return (int(match[1]), match[2]) if match else None


__all__ = [
    "COMMITS",
    "EPOCH_FILE",
    "ERRORS",
    "LOCK_FILE",
    "LOGS",
    "REPORTS",
    "RUN_FILE",
    "STRAYS",
    "SUMMARY_FILE",
    "VERIFIED_FILE",
    "data_file",
    "errors_file",
    "failure_file",
    "file_shard",
    "index_file",
    "legacy_marker",
    "marker_file",
    "marker_shard",
    "shard_name",
]
