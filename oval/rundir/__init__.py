"""The run directory: the one owner of its layout, its records and its commit protocol.

Everything that reads or writes a run directory (the planner, the workers, status, progress, every report,
the mixture builder, the golden export, the ablation) goes through this package; none of them formats a
shard name or opens a marker file itself.
"""

from oval.rundir.commit import (
    BadMarker,
    ShardCorrupt,
    check_files,
    clear_failure,
    commit_shard,
    drop_shard,
    encode_parquet,
    marked_shards,
    read_committed,
    read_failure,
    read_marker,
    record_failure,
    remove_temp_files,
)
from oval.rundir.fence import Fenced, RunConflict, begin_epoch, check_epoch, current_epoch, run_lock
from oval.rundir.identity import IDENTITY_KEYS, check_identity
from oval.rundir.layout import (
    COMMITS,
    LOGS,
    REPORTS,
    RUN_FILE,
    STRAYS,
    SUMMARY_FILE,
    data_file,
    errors_file,
    failure_file,
    file_shard,
    marker_file,
    shard_name,
)
from oval.rundir.marker import MARKER_VERSION, Failure, FileEntry, Marker, RunFile
from oval.rundir.migrate import legacy_markers, migrate, refuse_legacy
from oval.rundir.store import RunStore
from oval.rundir.strays import set_aside, unnamed_files
from oval.rundir.verify import VerifyCache
from oval.rundir.view import Markers, RunDir, TableCoverage, read_run_file

__all__ = [
    "IDENTITY_KEYS",
    "check_identity",
    "COMMITS",
    "LOGS",
    "MARKER_VERSION",
    "REPORTS",
    "RUN_FILE",
    "STRAYS",
    "SUMMARY_FILE",
    "BadMarker",
    "Failure",
    "Fenced",
    "FileEntry",
    "Marker",
    "Markers",
    "RunConflict",
    "RunDir",
    "RunFile",
    "RunStore",
    "ShardCorrupt",
    "TableCoverage",
    "VerifyCache",
    "begin_epoch",
    "check_epoch",
    "check_files",
    "clear_failure",
    "commit_shard",
    "current_epoch",
    "data_file",
    "drop_shard",
    "encode_parquet",
    "errors_file",
    "failure_file",
    "file_shard",
    "legacy_markers",
    "marked_shards",
    "marker_file",
    "migrate",
    "read_committed",
    "read_failure",
    "read_marker",
    "read_run_file",
    "record_failure",
    "refuse_legacy",
    "remove_temp_files",
    "run_lock",
    "set_aside",
    "shard_name",
    "unnamed_files",
]
