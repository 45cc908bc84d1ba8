"""What every stage shares: its declared inputs and output, and the per-shard batch it is called with.

A stage is a plain class: `setup()` takes the adapters once per worker, `process()` is a pure function of a
shard's batch (no file I/O, no Ray, no global random state), so tests call it directly on a dict batch.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
import pyarrow as pa
from pydantic import BaseModel

from oval.adapters.base import Adapter, ModelError
from oval.config import RunConfig
from oval.imaging import ImageDecodeError
from oval.masks import BoxMask, CorruptRleError, decode_box_mask


@dataclass
class ShardBatch:
    """The input of one stage for one shard."""

    shard_id: int
    frames: list[dict[str, Any]]
    tables: dict[str, pa.Table] = field(default_factory=dict)
    images: dict[str, np.ndarray | ImageDecodeError] = field(default_factory=dict)
    # `progress(n)`: n more of this batch's records are done. The worker sets it to feed the live bars; a
    # stage calls it as its records finish (once each), and it does nothing when nobody is watching.
    progress: Callable[[int], None] = field(default=lambda n: None, repr=False, compare=False)

    def rows(self, table: str) -> list[dict[str, Any]]:
        return self.tables[table].to_pylist()


@dataclass
class ShardResult:
    """Rows of the stage's output table, per-record failures, and counters for the progress funnel."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    stats: dict[str, int] = field(default_factory=dict)
    # Rows made without asking a model (the judge's near-duplicates, rejected unjudged). A shard whose every
    # model request went unanswered is an outage even when it holds such rows: the worker leaves it uncommitted.
    unrequested: int = 0

    def fail(self, record_id: str, kind: str, message: str, attempts: int = 1, image_path: str | None = None) -> None:
        self.errors.append(
            {
                "record_id": record_id,
                "error_kind": kind,
                "message": message,
                "attempts": attempts,
                "image_path": image_path,
            }
        )

    def fail_model(self, record_id: str, error: ModelError, image_path: str | None = None) -> None:
        self.fail(record_id, error.kind, error.message, error.attempts, image_path)

    def count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def proposal_mask(self, proposal: dict[str, Any]) -> BoxMask | None:
        """A `proposals` row's mask, decoded over its box alone; None, with the object failed as
        `corrupt_mask`, when its RLE is not a mask of the size stored with it (the shard's other objects go on)."""
        try:
            return decode_box_mask(proposal["mask_rle"], proposal["height"], proposal["width"])
        except CorruptRleError as exc:
            self.fail(proposal["object_id"], "corrupt_mask", f"proposals row {proposal['object_id']}: {exc}")
            return None


class Stage(ABC):
    """Base of the five labeling stages and the final assembly."""

    name: ClassVar[str]
    version: ClassVar[int] = 1
    output_table: ClassVar[str]
    output_model: ClassVar[type[BaseModel]]
    reads: ClassVar[tuple[str, ...]] = ()
    needs_pixels: ClassVar[bool] = False
    adapter_kinds: ClassVar[tuple[str, ...]] = ()
    # What one record of this stage is, for errors, output order and `resume --failed-only`: the rows of
    # `primary` keyed by `record_key`. Each record yields output rows or an error row, never silence.
    primary: ClassVar[str] = "frames"
    record_key: ClassVar[str] = "object_id"
    # How much must be recomputed to retry one record exactly as an uninterrupted run would have computed it:
    # the record alone, every record of its image (the judge deduplicates within an image), or the shard.
    retry_scope: ClassVar[Literal["record", "image", "shard"]] = "record"

    def __init__(self, run: RunConfig) -> None:
        self.run = run
        self.adapters: dict[str, Adapter] = {}

    def config(self) -> BaseModel | dict[str, Any]:
        """The part of the run config that changes this stage's output (it enters the fingerprint)."""
        return {}

    def setup(self, adapters: dict[str, Adapter]) -> None:
        missing = set(self.adapter_kinds) - set(adapters)
        if missing:
            raise ValueError(f"stage {self.name} needs adapters {sorted(missing)}")
        self.adapters = adapters

    def records(self, batch: ShardBatch) -> list[str]:
        """The keys of the records this stage owes a row or an error for, in output order."""
        table = batch.frames if self.primary == "frames" else batch.rows(self.primary)
        return [r[self.record_key] for r in table]

    @abstractmethod
    def process(self, batch: ShardBatch) -> ShardResult:
        """Compute the stage's rows for one shard."""

    def file_metadata(self) -> dict[str, str]:
        """Key-value metadata written into each output Parquet file's schema (readers of the files see it)."""
        return {}

    def shard_stats(self, rows: list[dict[str, Any]]) -> dict[str, int]:
        """Counters of a whole shard, computed from all its rows (after a delta too, so nothing is counted
        twice); the worker records them in the shard's marker. Every stage's rows are objects."""
        return {"objects": len(rows)}
