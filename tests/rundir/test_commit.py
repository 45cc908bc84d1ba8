"""The commit protocol and the typed records: what counts as committed, and what a reader may trust."""

import json
import os

import pyarrow as pa
import pytest

from oval.rundir import (
    BadMarker,
    Fenced,
    Markers,
    RunStore,
    ShardCorrupt,
    begin_epoch,
    check_files,
    commit_shard,
    drop_shard,
    marker_file,
    read_committed,
    read_marker,
)

REL = "objects/shard-00000.parquet"


def _commit(store: RunStore, fingerprint: str = "fp1", n: int = 1000, epoch: int | None = None):
    table = pa.table({"object_id": [f"o{i}" for i in range(n)], "x": list(range(n))})
    return commit_shard(store, "objects", 0, fingerprint, {REL: table}, {"rows": n}, epoch=epoch)


def _committed(store: RunStore, fingerprint: str, shard: int = 0, deep: bool = True) -> bool:
    marker = Markers(store).current("objects", shard, fingerprint)
    return marker is not None and check_files(store, marker, deep) is None


def test_committed_shard_reads_back_and_is_recognised(tmp_path):
    store = RunStore.open(str(tmp_path))
    marker = _commit(store)
    assert _committed(store, "fp1")
    assert read_committed(store, REL, marker).column("x").to_pylist()[:3] == [0, 1, 2]
    assert not any(".tmp-" in name for name in os.listdir(tmp_path / "objects"))
    # Table folders hold only Parquet: the marker lives under _commits/.
    assert os.listdir(tmp_path / "objects") == ["shard-00000.parquet"]
    assert (tmp_path / "_commits" / "objects" / "shard-00000.json").is_file()


def test_other_fingerprint_or_missing_marker_is_not_committed(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store)
    assert not _committed(store, "fp2")
    assert not _committed(store, "fp1", shard=1)
    os.remove(tmp_path / marker_file("objects", 0))
    assert not _committed(store, "fp1")


def test_truncated_shard_is_detected(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store)
    path = tmp_path / REL
    path.write_bytes(path.read_bytes()[:-100])
    assert not _committed(store, "fp1", deep=False)


def test_bit_flip_is_detected_by_the_deep_check_and_never_read(tmp_path):
    store = RunStore.open(str(tmp_path))
    marker = _commit(store)
    path = tmp_path / REL
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: passes a footer check, fails the checksum
    path.write_bytes(bytes(data))
    assert _committed(store, "fp1", deep=False)
    assert not _committed(store, "fp1", deep=True)
    with pytest.raises(ShardCorrupt, match="sha256"):
        read_committed(store, REL, marker)


def test_recommit_replaces_marker_and_data(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store, "fp1", n=10)
    _commit(store, "fp2", n=5)
    marker = read_marker(store, "objects", 0)
    assert marker.fingerprint == "fp2" and read_committed(store, REL, marker).num_rows == 5


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b"[1, 2, 3]", "not a commit marker"),
        (b'{"version": 1, "table": "objects", "shard_id": 0}', "fingerprint: Field required"),
        (b'{"version": 1, "tab', "not valid JSON"),
        (b"\xff\xfe\x00garbage", "not valid JSON"),
    ],
)
def test_a_marker_of_the_wrong_shape_is_a_bad_marker_naming_the_file(tmp_path, content, why):
    store = RunStore.open(str(tmp_path))
    _commit(store)
    (tmp_path / marker_file("objects", 0)).write_bytes(content)
    with pytest.raises(BadMarker, match=why) as info:
        read_marker(store, "objects", 0)
    assert str(tmp_path / marker_file("objects", 0)) in str(info.value)
    markers = Markers(store)
    assert markers.current("objects", 0, "fp1") is None and why.split(":")[0] in markers.problem("objects", 0)
    drop_shard(store, "objects", 0)  # an unreadable marker's shard still goes entirely
    assert not (tmp_path / REL).exists() and not (tmp_path / marker_file("objects", 0)).exists()


def test_a_worker_of_an_older_epoch_cannot_commit(tmp_path):
    store = RunStore.open(str(tmp_path))
    old = begin_epoch(store)
    _commit(store, "fp1", n=3, epoch=old)
    assert read_marker(store, "objects", 0).epoch == old
    new = begin_epoch(store)
    assert new == old + 1
    with pytest.raises(Fenced, match=f"epoch {old} was superseded by epoch {new}"):
        _commit(store, "fp2", n=5, epoch=old)
    marker = read_marker(store, "objects", 0)
    assert marker.fingerprint == "fp1" and marker.epoch == old  # nothing of the fenced commit landed
    assert json.loads((tmp_path / "_commits" / "epoch.json").read_text())["epoch"] == new


def test_the_run_directory_reference_is_generated_from_the_models():
    from pathlib import Path

    from oval.rundir.reference import render

    doc = Path(__file__).parents[2] / "docs" / "reference" / "run-directory.md"
    assert doc.read_text() == render(), "stale: run `python -m oval.reference`"


def test_a_small_shard_is_written_with_snappy_and_a_bulky_one_with_zstd(tmp_path):
    """zstd's fixed cost per column chunk dominates reading a small shard; a bulky one is much smaller."""
    import pyarrow.parquet as pq

    from oval.rundir.commit import ZSTD_FROM_BYTES, encode_parquet

    small = pa.table({"object_id": [f"o{i}" for i in range(263)], "label": ["a wooden chair"] * 263})
    bulky = pa.table({"rle": [f"{i} 17 4 9 " * 60 for i in range(2000)]})
    assert small.nbytes < ZSTD_FROM_BYTES <= bulky.nbytes
    for table, codec in ((small, "SNAPPY"), (bulky, "ZSTD")):
        data = encode_parquet(table)
        source = pq.ParquetFile(pa.BufferReader(data))
        assert {source.metadata.row_group(0).column(c).compression for c in range(table.num_columns)} == {codec}
        assert source.read().equals(table)
    store = RunStore.open(str(tmp_path / "run"))
    marker = commit_shard(store, "objects", 0, "fp", {REL: small}, {"rows": 263})
    assert read_committed(store, REL, marker).equals(small)
