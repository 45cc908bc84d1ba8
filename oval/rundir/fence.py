"""One writer per run directory: a lock for the driver, and a lock epoch that fences its workers.

The flock on `R/.lock` keeps two drivers apart, but a driver killed with SIGKILL leaves its Ray workers
running for a while, and they would go on committing into a run a new driver now owns. So every `label`
or `resume` takes a new epoch (a counter in `R/_commits/epoch.json`, written under the lock); its workers
carry that number and check it before the first file and again before the marker of every commit. A worker
of an older epoch raises `Fenced` and writes nothing more. Between the check and the write there is a
window of one file write: a file a fenced worker rewrote in it no longer matches the new marker's sha256,
so it is found and recomputed, never trusted. A counter in a file works the same on object storage.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator

from pyarrow.fs import S3FileSystem

from oval.rundir.layout import EPOCH_FILE, LOCK_FILE
from oval.rundir.store import RunStore


class RunConflict(Exception):
    """The run directory belongs to a different run, is in use, or is not a run directory."""


class Fenced(Exception):
    """A worker of an earlier driver tried to commit into a run that a newer driver now owns."""


def current_epoch(store: RunStore) -> int:
    try:
        data = store.read_json(EPOCH_FILE)
    except ValueError:
        return 0  # a torn epoch file: the next driver writes a fresh one above every epoch a marker names
    return int(data.get("epoch", 0)) if isinstance(data, dict) and isinstance(data.get("epoch"), int) else 0


def begin_epoch(store: RunStore, floor: int = 0) -> int:
    """Take the next epoch (above `floor`, the largest epoch any marker names) and make it the current one."""
    epoch = max(current_epoch(store), floor) + 1
    owner = {"epoch": epoch, "pid": os.getpid(), "host": socket.gethostname(), "started_at": time.time()}
    store.write_bytes_atomic(EPOCH_FILE, json.dumps(owner).encode())
    return epoch


def check_epoch(store: RunStore, epoch: int | None) -> None:
    """Raise `Fenced` unless `epoch` is the run's current one (None: an unfenced writer, e.g. a test)."""
    if epoch is None:
        return
    now = current_epoch(store)
    if now != epoch:
        raise Fenced(f"{store.root}: lock epoch {epoch} was superseded by epoch {now} (a newer driver owns the run)")


@contextlib.contextmanager
def run_lock(store: RunStore) -> Iterator[None]:
    """One driver per local run directory: a second `oval label` on it fails at once instead of racing."""
    if not store.is_local:
        if isinstance(store.fs, S3FileSystem):
            from oval.rundir.lease import S3Lease

            with S3Lease(store.root):  # object stores have no flock: a lease object with a conditional PUT
                yield
            return
        yield  # another object store: no lease yet; the epoch still fences an earlier driver's workers
        return
    fd = os.open(os.path.join(store.root, LOCK_FILE), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            raise RunConflict(f"{store.root}: another oval process is writing to this run directory") from exc
        yield
    finally:
        os.close(fd)  # closing releases the lock, also when the process is killed


__all__ = ["Fenced", "RunConflict", "begin_epoch", "check_epoch", "current_epoch", "run_lock"]
