"""One driver per run directory on object storage, where there is no flock: a lease object.

`R/_commits/lease.json` names its owner and an expiry. A driver creates it with a conditional PUT
(`If-None-Match: *`), so of two drivers starting together exactly one succeeds; it renews it every third of
the lease's time with `If-Match` on the ETag it last wrote, so a renewal can never overwrite a lease another
driver has taken; and it deletes it when it ends. A driver that dies stops renewing, and once the lease has
expired the next driver takes it over (again with `If-Match`, so two successors cannot both win). The lease
keeps drivers apart; the lock epoch (`fence.py`) keeps an old driver's workers from committing. Expiry
compares clocks of different machines: keep their skew well under `ttl` (NTP does).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import uuid
from typing import Any

from oval.paths import s3_client
from oval.rundir.fence import RunConflict
from oval.rundir.layout import COMMITS

LEASE_FILE = f"{COMMITS}/lease.json"
DEFAULT_TTL = 60.0  # seconds; OVAL_LEASE_TTL overrides it (how long a crashed driver blocks the next one)


def lease_ttl() -> float:
    value = os.environ.get("OVAL_LEASE_TTL")
    try:
        ttl = float(value) if value else DEFAULT_TTL
    except ValueError as exc:
        raise RunConflict(f"OVAL_LEASE_TTL={value!r}: not a number of seconds") from exc
    if ttl <= 0:
        raise RunConflict(f"OVAL_LEASE_TTL={value!r}: must be positive")
    return ttl


def _precondition_failed(exc: Exception) -> bool:
    response = getattr(exc, "response", {}) or {}
    return response.get("Error", {}).get("Code") in ("PreconditionFailed", "ConditionalRequestConflict")


class S3Lease:
    """The lease of the run directory `bucket/prefix` (a `RunStore.root` on S3)."""

    def __init__(self, root: str, ttl: float | None = None) -> None:
        self.bucket, _, prefix = root.partition("/")
        self.key = f"{prefix}/{LEASE_FILE}" if prefix else LEASE_FILE
        self.uri = f"s3://{root}"
        self.ttl = ttl or lease_ttl()
        self.owner = {"token": uuid.uuid4().hex, "host": socket.gethostname(), "pid": os.getpid()}
        self.etag: str | None = None
        self.lost = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.s3 = s3_client()

    def _body(self) -> bytes:
        return json.dumps({**self.owner, "expires_at": time.time() + self.ttl}).encode()

    def _put(self, **condition: str) -> str:
        return self.s3.put_object(Bucket=self.bucket, Key=self.key, Body=self._body(), **condition)["ETag"]

    def acquire(self) -> None:
        for _ in range(3):  # the holder may release between our PUT and our GET: then simply try again
            try:
                self.etag = self._put(IfNoneMatch="*")
                return
            except Exception as exc:
                if not _precondition_failed(exc):
                    raise
            try:
                current = self.s3.get_object(Bucket=self.bucket, Key=self.key)
            except self.s3.exceptions.NoSuchKey:
                continue
            self._take_over(current)
            return
        raise RunConflict(f"{self.uri}: the lease changed hands three times while this driver started; run again")

    def _take_over(self, current: dict[str, Any]) -> None:
        """Take the lease `current` (as read) if it has expired, else refuse naming its holder."""
        try:
            holder = json.loads(current["Body"].read())
            expires = float(holder["expires_at"])
        except (ValueError, KeyError, TypeError):
            holder, expires = {}, 0.0  # a torn lease names nobody: it is taken over like an expired one
        if expires > time.time():
            raise RunConflict(
                f"{self.uri}: another oval driver holds this run directory (host {holder.get('host')}, pid "
                f"{holder.get('pid')}) for {expires - time.time():.0f} s more; it renews the lease while it "
                f"runs, so wait for it to finish, or, if it died, run again once its lease has expired"
            )
        try:
            self.etag = self._put(IfMatch=current["ETag"])
        except Exception as exc:
            if _precondition_failed(exc):
                raise RunConflict(f"{self.uri}: another oval driver took over the expired lease first") from exc
            raise

    def _renew(self) -> None:
        while not self._stop.wait(self.ttl / 3):
            try:
                self.etag = self._put(IfMatch=self.etag)
            except Exception as exc:
                if _precondition_failed(exc):  # taken over: our workers are fenced by the new driver's epoch
                    self.lost.set()
                    return
                # A transient error: the lease still has two thirds of its time; try again next round.

    def __enter__(self) -> S3Lease:
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            self.acquire()
        except (BotoCoreError, ClientError) as exc:  # no credentials, no such bucket, endpoint unreachable
            raise RunConflict(f"{self.uri}: cannot take the run directory's lease: {exc}") from exc
        self._thread = threading.Thread(target=self._renew, daemon=True, name="oval-lease")
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join()
        if not self.lost.is_set():
            try:
                current = self.s3.head_object(Bucket=self.bucket, Key=self.key)
                if current["ETag"] == self.etag:  # still ours: free it for the next driver at once
                    self.s3.delete_object(Bucket=self.bucket, Key=self.key)
            except Exception:
                pass  # it expires by itself


__all__ = ["DEFAULT_TTL", "LEASE_FILE", "S3Lease", "lease_ttl"]
