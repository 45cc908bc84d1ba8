"""A PyTorch `IterableDataset` over a mixture's example shards, for the fine-tuning loop that consumes it.

The epoch's order is fixed by (seed, epoch) alone: the shards in a seeded permutation, each shard's rows
in a seeded permutation of their own. Rank r of W takes the r-th contiguous block of that sequence (blocks
differ by at most one example, or are cut to the same length with `drop_last`), so ranks never overlap and
together see every example once. Inside a rank the sequence is cut into batches of `batch_size`, and
DataLoader worker k of K yields batches k, k+K, k+2K, ...: PyTorch's DataLoader takes batches from its
workers in turn, so the loop receives the rank's sequence in order, whatever K is. That makes resuming
exact: `start_step=S` skips the S batches the loop has already consumed. Give the DataLoader the same
`batch_size`.

Each shard is read (and checked against its marker's sha256) by the worker that needs it, once per epoch;
images are never opened here unless `load_image` is given, which then runs inside the workers.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from oval.mixtures.driver import MANIFEST
from oval.mixtures.paths import resolve_image
from oval.mixtures.shard import EXAMPLES
from oval.rundir import Markers, RunStore, data_file, read_committed

FIELDS = ("example_id", "dataset", "image_id", "image_path", "task", "subtask", "prompt", "answer")


class IncompleteMixture(ValueError):
    """The mixture has shards that are not committed under its manifest's recipe."""


class MixtureDataset(IterableDataset):
    """The examples of the mixture at `mixture` (a folder or an s3:// URI written by `oval mix`).

    Each item is a dict of `FIELDS` (strings), plus `image` when `load_image` is given (called with the
    image path, inside the worker); `image_path` is full, resolved against the manifest's `image_root` or
    the `image_root` given (where the images are on this machine). `rank` and `world_size` default to
    torch.distributed's when it is initialised, else 0 and 1. Call `set_epoch(e)` before each epoch, as
    with `DistributedSampler`.
    """

    def __init__(
        self,
        mixture: str,
        batch_size: int,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
        start_step: int = 0,
        drop_last: bool = False,
        load_image: Callable[[str], Any] | None = None,
        image_root: str | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
        self.world_size = (
            world_size if world_size is not None else (torch.distributed.get_world_size() if distributed else 1)
        )
        self.rank = rank if rank is not None else (torch.distributed.get_rank() if distributed else 0)
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank {self.rank} is not in 0..{self.world_size - 1}")
        self.mixture, self.batch_size, self.seed = mixture, batch_size, seed
        self.start_step, self.drop_last, self.load_image = start_step, drop_last, load_image
        self.epoch = 0
        store = RunStore.open(mixture, create=False)
        try:
            manifest = json.loads(store.read_bytes(MANIFEST))
        except FileNotFoundError as exc:
            raise IncompleteMixture(f"{mixture}: no {MANIFEST}; is this a mixture written by `oval mix`?") from exc
        # Relative image paths resolve against the manifest's image root, or the one given (images moved).
        relative = manifest.get("image_paths", "absolute") == "relative"
        self.image_root = (image_root or manifest.get("image_root")) if relative else None
        markers = Markers.listed(store)
        self._markers = {}
        missing = []
        for shard in range(manifest["shards"]):
            marker = markers.current(EXAMPLES, shard, manifest["fingerprint"])
            if marker is None:
                missing.append(shard)
            else:
                self._markers[shard] = marker
        if missing:
            raise IncompleteMixture(
                f"{mixture}: {len(missing)} of {manifest['shards']} example shards are not committed (e.g. shard "
                f"{missing[0]}); run `oval mix` again to finish it"
            )
        self._rows = np.array([self._markers[s].rows for s in range(manifest["shards"])], dtype=np.int64)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _block(self) -> tuple[int, int]:
        """This rank's [begin, end) in the epoch's sequence."""
        total = int(self._rows.sum())
        if self.drop_last:
            per = total // self.world_size
            return self.rank * per, (self.rank + 1) * per
        return self.rank * total // self.world_size, (self.rank + 1) * total // self.world_size

    def __len__(self) -> int:
        """Examples this rank yields in an epoch (from `start_step` on)."""
        begin, end = self._block()
        return max(0, end - begin - self.start_step * self.batch_size)

    def _sequence(self, begin: int, end: int) -> tuple[np.ndarray, np.ndarray]:
        """(shard, row) of the examples at [begin, end) of the epoch's order; only the shards that block
        touches are permuted, so a worker holds its own part of the order, never the whole epoch's."""
        shards = np.random.default_rng([self.seed, self.epoch]).permutation(len(self._rows))
        ends = np.cumsum(self._rows[shards])
        starts = ends - self._rows[shards]
        touched = np.flatnonzero((starts < end) & (ends > begin))
        shard_parts, row_parts = [], []
        for k in touched:
            shard = int(shards[k])
            rows = np.random.default_rng([self.seed, self.epoch, shard]).permutation(self._rows[shard])
            lo, hi = max(begin, starts[k]) - starts[k], min(end, ends[k]) - starts[k]
            shard_parts.append(np.full(hi - lo, shard))
            row_parts.append(rows[lo:hi])
        if not shard_parts:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(shard_parts), np.concatenate(row_parts)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info else (0, 1)
        begin, end = self._block()
        first = begin + self.start_step * self.batch_size
        shard_col, row_col = self._sequence(first, end)
        store = RunStore.open(self.mixture, create=False)
        cached: tuple[int, dict[str, list[Any]]] | None = None
        for batch, at in enumerate(range(0, end - first, self.batch_size)):
            if batch % workers != worker:
                continue
            for i in range(at, min(at + self.batch_size, end - first)):
                shard, row = int(shard_col[i]), int(row_col[i])
                if cached is None or cached[0] != shard:
                    rel = data_file(EXAMPLES, shard)
                    table = read_committed(store, rel, self._markers[shard]).select(list(FIELDS))
                    cached = (shard, table.to_pydict())
                item = {name: cached[1][name][row] for name in FIELDS}
                if self.image_root:
                    item["image_path"] = resolve_image(self.image_root, item["image_path"])
                if self.load_image is not None:
                    item["image"] = self.load_image(item["image_path"])
                yield item


__all__ = ["FIELDS", "IncompleteMixture", "MixtureDataset"]
