"""The listed snapshot of a run's markers: the same answers as reading every marker, from listings and the index."""

from __future__ import annotations

import hashlib
import json
import os

import boto3
import pyarrow as pa
import pyarrow.fs as pafs
import pytest

from oval.rundir import Markers, RunStore, commit_shard, data_file, marker_file, record_failure
from oval.rundir.index import read_index
from oval.rundir.layout import index_file
from oval.rundir.listing import Listed, Listing

TABLE = "objects"


def _commit(store: RunStore, shard: int, fingerprint: str = "fp", rows: int = 50) -> None:
    table = pa.table({"object_id": [f"s{shard}-o{i}" for i in range(rows)], "x": list(range(rows))})
    commit_shard(store, TABLE, shard, fingerprint, {data_file(TABLE, shard): table}, {"rows": rows})


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return RunStore.open(str(tmp_path / "run"))
    request.getfixturevalue("s3")
    bucket = f"listing-{hashlib.sha256(request.node.nodeid.encode()).hexdigest()[:12]}"
    boto3.client("s3").create_bucket(Bucket=bucket)
    return RunStore.open(f"s3://{bucket}/run")


def test_a_listed_snapshot_answers_as_reading_each_marker_does(store):
    for shard in range(5):
        _commit(store, shard, "fp" if shard != 3 else "old")
    record_failure(store, TABLE, 4, "fp", "Traceback: boom")
    store.write_bytes_atomic(marker_file(TABLE, 2), b'{"version": 1, "table"')  # torn
    direct, listed = Markers(store), Markers.listed(store)
    for shard in range(7):  # 5 and 6 have nothing at all
        assert listed.problem(TABLE, shard) == direct.problem(TABLE, shard)
        assert listed.current(TABLE, shard, "fp") == direct.current(TABLE, shard, "fp")
        assert listed.failure(TABLE, shard) == direct.failure(TABLE, shard)
    assert listed.shards(TABLE) == [0, 1, 2, 3, 4]
    assert listed.current(TABLE, 0, "fp") is not None and listed.current(TABLE, 3, "fp") is None
    assert listed.failure(TABLE, 4).first_line == "Traceback: boom"
    assert listed.files_problem(listed.get(TABLE, 0), deep=True) is None


def test_a_changed_or_truncated_file_is_found_from_the_listing(store):
    _commit(store, 0)
    _commit(store, 1)
    marker0, marker1 = Markers(store).get(TABLE, 0), Markers(store).get(TABLE, 1)
    original = store.read_bytes(data_file(TABLE, 0))
    store.write_bytes_atomic(data_file(TABLE, 0), bytes(b ^ 0xFF for b in original))  # same size, other bytes
    store.write_bytes_atomic(data_file(TABLE, 1), store.read_bytes(data_file(TABLE, 1))[:-10])
    listed = Markers.listed(store)
    assert listed.files_problem(marker0, deep=False) is None  # the size still matches
    assert "does not match its sha256" in listed.files_problem(marker0, deep=True)
    assert "has" in listed.files_problem(marker1, deep=False) and "truncated or rewritten" in listed.files_problem(
        marker1, deep=False
    )


def test_refresh_sees_a_new_and_a_rewritten_marker(store):
    _commit(store, 0, "old")
    listed = Markers.listed(store)
    assert listed.current(TABLE, 0, "fp") is None and listed.shards(TABLE) == [0]
    _commit(store, 0, "fp")
    _commit(store, 1, "fp")
    assert listed.current(TABLE, 1, "fp") is None  # a snapshot: not listed when it was taken
    listed.refresh(TABLE)
    assert listed.current(TABLE, 0, "fp") is not None and listed.current(TABLE, 1, "fp") is not None


def test_on_s3_an_unchanged_marker_comes_from_the_index_and_a_rewritten_one_is_read(s3):
    boto3.client("s3").create_bucket(Bucket="listing-index")
    store = RunStore.open("s3://listing-index/run")
    for shard in range(20):
        _commit(store, shard)
    first = Markers.listed(store)
    assert len(first.readable([TABLE])) == 20 and first.reads == 20
    assert first.save_index() == 1
    assert len(read_index(store, TABLE)) == 20
    s3.reset()
    again = Markers.listed(store)
    assert len(again.readable([TABLE])) == 20 and again.reads == 0
    assert again.save_index() == 0  # nothing changed: the index is not rewritten
    assert s3.snapshot() == {"LIST": 1, "GET": 1}  # the marker folder and the index, whatever the shard count
    # A marker rewritten by a later commit has another ETag: it is read, never taken from the index.
    _commit(store, 7, "fp2")
    third = Markers.listed(store)
    assert third.current(TABLE, 7, "fp") is None and third.current(TABLE, 7, "fp2") is not None
    assert third.reads == 1
    # An index of another format is ignored: every marker is read again.
    store.write_bytes_atomic(index_file(TABLE), json.dumps({"not": "an index"}).encode())
    fourth = Markers.listed(store)
    assert len(fourth.readable([TABLE])) == 20 and fourth.reads == 20


def test_an_etag_that_is_not_the_md5_never_condemns_a_file_the_sha256_vouches_for(store):
    """AWS lists SSE-KMS and SSE-C encrypted objects with an ETag that is not their MD5."""
    _commit(store, 0)
    marker = Markers(store).get(TABLE, 0)
    entry = marker.files[data_file(TABLE, 0)]
    other_md5 = marker.model_copy(update={"files": {entry.path: entry.model_copy(update={"md5": "0" * 32})}})
    listed = Markers.listed(store)
    assert listed.files_problem(other_md5, deep=True) is None  # read, and its sha256 matches
    store.write_bytes_atomic(entry.path, bytes(b ^ 1 for b in store.read_bytes(entry.path)))
    assert "does not match its sha256" in Markers.listed(store).files_problem(other_md5, deep=True)


def _pyarrow_listing(folder) -> list[tuple[str, int, int]]:
    """What pyarrow's own listing says of the files in `folder`: (name, size, mtime in ns), by name."""
    infos = pafs.LocalFileSystem().get_file_info(pafs.FileSelector(str(folder)))
    return sorted((i.base_name, i.size, i.mtime_ns) for i in infos if i.type == pafs.FileType.File)


def test_a_local_folder_lists_its_files_as_pyarrow_does_without_its_folders_or_dangling_links(tmp_path):
    store = RunStore.open(str(tmp_path / "run"))
    folder = tmp_path / "run" / "annotations"
    folder.mkdir()
    for name, size in (("b.parquet", 3), ("a.parquet", 1000), ("c.json", 0)):
        (folder / name).write_bytes(b"x" * size)
    os.utime(folder / "a.parquet", ns=(1_700_000_000_123_456_789, 1_700_000_000_123_456_789))
    (folder / "sub").mkdir()
    (folder / "link.parquet").symlink_to(folder / "a.parquet")  # followed, as pyarrow follows it
    (folder / "dangling.parquet").symlink_to(folder / "gone")  # nothing to list: not a file
    listed = Listing(store).folder("annotations")
    assert sorted((name, e.size, int(e.stamp)) for name, e in listed.items()) == _pyarrow_listing(folder)
    assert list(listed) == ["a.parquet", "b.parquet", "c.json", "link.parquet"]
    assert listed["link.parquet"] == listed["a.parquet"] == Listed(1000, "1700000000123456789")
    assert Listing(store).lines("annotations") == "".join(
        f"\nannotations/{name} {size} {mtime}" for name, size, mtime in _pyarrow_listing(folder)
    )
    assert Listing(store).folder("missing") == {} and Listing(store).lines("missing") == ""
    (tmp_path / "run" / "a-file").write_bytes(b"")
    assert Listing(store).folder("a-file") == {}
