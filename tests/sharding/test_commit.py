import os

import pyarrow as pa
import pytest

from oval.sharding import RunStore, ShardCorrupt, commit_shard, is_committed, read_committed, read_marker

REL = "objects/shard-00000.parquet"


def _commit(store: RunStore, fingerprint: str = "fp1", n: int = 1000) -> dict:
    table = pa.table({"object_id": [f"o{i}" for i in range(n)], "x": list(range(n))})
    return commit_shard(store, "objects", 0, fingerprint, {REL: table}, {"rows": n})


def test_committed_shard_reads_back_and_is_recognised(tmp_path):
    store = RunStore.open(str(tmp_path))
    marker = _commit(store)
    assert is_committed(store, "objects", 0, "fp1")
    assert read_committed(store, REL, marker).column("x").to_pylist()[:3] == [0, 1, 2]
    assert not any(".tmp-" in name for name in os.listdir(tmp_path / "objects"))


def test_other_fingerprint_or_missing_marker_is_not_committed(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store)
    assert not is_committed(store, "objects", 0, "fp2")
    assert not is_committed(store, "objects", 1, "fp1")
    os.remove(tmp_path / "objects" / "_shard-00000.done.json")
    assert not is_committed(store, "objects", 0, "fp1")


def test_truncated_shard_is_detected(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store)
    path = tmp_path / REL
    path.write_bytes(path.read_bytes()[:-100])
    assert not is_committed(store, "objects", 0, "fp1", deep=False)


def test_bit_flip_is_detected_by_the_deep_check_and_never_read(tmp_path):
    store = RunStore.open(str(tmp_path))
    marker = _commit(store)
    path = tmp_path / REL
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size: passes a footer check, fails the checksum
    path.write_bytes(bytes(data))
    assert is_committed(store, "objects", 0, "fp1", deep=False)
    assert not is_committed(store, "objects", 0, "fp1", deep=True)
    with pytest.raises(ShardCorrupt, match="sha256"):
        read_committed(store, REL, marker)


def test_recommit_replaces_marker_and_data(tmp_path):
    store = RunStore.open(str(tmp_path))
    _commit(store, "fp1", n=10)
    _commit(store, "fp2", n=5)
    marker = read_marker(store, "objects", 0)
    assert marker["fingerprint"] == "fp2" and read_committed(store, REL, marker).num_rows == 5
