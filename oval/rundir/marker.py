"""The typed records of a run directory: a shard's commit marker, a shard's failure, and run.json.

Parsing is the check: a marker that does not fit `Marker` (wrong JSON shape, a missing field, a file entry
without its sha256) is a corrupt shard, recomputed with a line that names the file and why; never a crash.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

MARKER_VERSION = 1


class _Record(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class FileEntry(_Record):
    """One file a marker vouches for."""

    path: str = Field(description="Path relative to the run directory.")
    rows: int = Field(ge=0, description="Rows (Parquet) or lines (JSONL).")
    bytes: int = Field(ge=0, description="Size in bytes.")
    sha256: str = Field(min_length=64, max_length=64, description="sha256 of the file's bytes.")
    md5: str | None = Field(
        default=None,
        min_length=32,
        max_length=32,
        description="MD5 of the file's bytes: what S3 lists as a single-part object's ETag, so a listing can "
        "check the content without a download (None in markers written before it was kept).",
    )
    schema_hash: str | None = Field(default=None, description="Hash of the Arrow schema (None for text files).")


class Marker(_Record):
    """The commit of one (table, shard): written last, after every file it names."""

    version: int = Field(description="Marker format version; another version means the shard is recomputed.")
    table: str = Field(description="Table the shard belongs to.")
    shard_id: int = Field(ge=0, description="Shard number.")
    fingerprint: str = Field(description="The table's fingerprint when the shard was computed.")
    files: dict[str, FileEntry] = Field(description="Every file of the shard, by relative path.")
    stats: dict[str, Any] = Field(default_factory=dict, description="Counters of the shard (rows, errors, ...).")
    inputs: dict[str, str] = Field(
        default_factory=dict, description="sha256 of the data file of every input shard it was computed from."
    )
    lineage: list[str] = Field(
        default_factory=list, description="sha256 of the earlier versions it was merged from (failed-only retries)."
    )
    epoch: int | None = Field(default=None, description="Lock epoch of the driver whose worker wrote it.")
    committed_at: float = Field(description="Unix time of the commit.")

    @property
    def data_rel(self) -> str:
        from oval.rundir.layout import data_file

        return data_file(self.table, self.shard_id)

    @property
    def data_sha(self) -> str:
        """The sha256 of the main data file: the identity of the shard's content, what downstream records."""
        entry = self.files.get(self.data_rel)
        return entry.sha256 if entry else ""

    @property
    def rows(self) -> int:
        return int(self.stats.get("rows", 0))

    @property
    def errors(self) -> int:
        return int(self.stats.get("errors", 0))

    @property
    def error_rows(self) -> int:
        """Rows of the error files this marker vouches for (`errors/<stage>/...`): `errors` counted from the
        file entries, which every marker has, not from a counter some older markers lack."""
        from oval.rundir.layout import ERRORS

        return sum(entry.rows for rel, entry in self.files.items() if rel.startswith(f"{ERRORS}/"))


class Failure(_Record):
    """A (stage, shard) that raised as a whole; it stays uncommitted and the next run tries it again."""

    table: str = Field(description="Table the stage writes.")
    shard_id: int = Field(ge=0, description="Shard number.")
    fingerprint: str = Field(description="The table's fingerprint when it failed (a new config retries anew).")
    error: str = Field(description="The exception and its traceback.")
    at: float = Field(description="Unix time of the failure.")
    epoch: int | None = Field(default=None, description="Lock epoch of the driver whose worker failed.")

    @property
    def first_line(self) -> str:
        return (self.error.splitlines() or [""])[0]


class RunFile(BaseModel):
    """run.json: what the run is (its config) and every table's fingerprint when it was last planned."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    oval_version: str = Field(description="OVAL version that last planned the run.")
    config: dict[str, Any] = Field(description="The resolved RunConfig.")
    fingerprints: dict[str, str] = Field(description="Fingerprint of every table, by table name.")
    shards: int = Field(ge=0, description="Number of frame shards.")
    inputs: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description=(
            "What each table's fingerprint hashed, by table name: its stage and code version, config, adapters' "
            "identity, the fingerprints of the tables it reads and the seed (empty in a run.json of an older "
            "OVAL). A plan compares it with the new run's to say why a table is computed again."
        ),
    )


def why_invalid(exc: ValidationError) -> str:
    """A one-line reason from a pydantic error: where in the record, and what was wrong."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "the top level"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{where}: {first['msg']}{more}"


__all__ = ["MARKER_VERSION", "Failure", "FileEntry", "Marker", "RunFile", "why_invalid"]
