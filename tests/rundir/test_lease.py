"""The S3 lease, against a real S3 protocol server: one driver at a time, expiry, no lost updates."""

from __future__ import annotations

import json
import time

import boto3
import pytest

from oval.rundir import RunConflict
from oval.rundir.lease import S3Lease

BUCKET = "oval-lease"


@pytest.fixture(scope="module")
def bucket(s3_server):
    boto3.client("s3").create_bucket(Bucket=BUCKET)
    return BUCKET


def _lease_body(run: str) -> dict:
    return json.loads(boto3.client("s3").get_object(Bucket=BUCKET, Key=f"{run}/_commits/lease.json")["Body"].read())


def test_a_second_driver_is_refused_while_the_first_holds_the_lease(bucket):
    with S3Lease(f"{bucket}/runs/a") as first:
        assert _lease_body("runs/a")["token"] == first.owner["token"]
        with pytest.raises(RunConflict, match="another oval driver holds this run directory"):
            S3Lease(f"{bucket}/runs/a").acquire()
    second = S3Lease(f"{bucket}/runs/a")  # released on exit: the next driver gets it at once
    second.acquire()
    assert _lease_body("runs/a")["token"] == second.owner["token"]


def test_an_expired_lease_is_taken_over_and_its_old_owner_notices(bucket):
    crashed = S3Lease(f"{bucket}/runs/b", ttl=0.6)
    crashed.acquire()  # never renewed: as if its driver died
    time.sleep(0.8)
    with S3Lease(f"{bucket}/runs/b", ttl=30) as successor:
        assert _lease_body("runs/b")["token"] == successor.owner["token"]
        # The old owner coming back cannot overwrite it: its renewal is conditional on its own ETag.
        crashed._stop.clear()
        crashed._thread = None
        with pytest.raises(Exception, match="PreconditionFailed"):
            crashed._put(IfMatch=crashed.etag)
    assert not successor.lost.is_set()


def test_a_renewed_lease_outlives_its_ttl(bucket):
    with S3Lease(f"{bucket}/runs/c", ttl=0.9) as holder:
        time.sleep(1.5)  # renewed every 0.3 s
        with pytest.raises(RunConflict):
            S3Lease(f"{bucket}/runs/c").acquire()
        assert not holder.lost.is_set()
