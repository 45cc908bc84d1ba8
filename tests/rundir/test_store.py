"""The run directory's store: what a folder holds, the same on local disk as pyarrow's filesystems say."""

from __future__ import annotations

import pyarrow.fs as pafs
import pytest

from oval.rundir import RunStore


def test_a_local_folder_names_its_entries_as_pyarrow_does(tmp_path):
    store = RunStore.open(str(tmp_path / "run"))
    for rel in ("frames/x.parquet", "frames/.hidden", "_commits/frames/shard-00001.json", "run.json"):
        (tmp_path / "run" / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "run" / rel).write_bytes(b"{}")
    for rel in ("", "frames", "_commits", "_commits/frames"):
        infos = pafs.LocalFileSystem().get_file_info(pafs.FileSelector(store.path(rel)))
        assert store.list_dir(rel) == sorted(i.base_name for i in infos)
    assert store.list_dir("") == ["_commits", "frames", "run.json"]
    assert store.list_dir("nothing/here") == []
    with pytest.raises(NotADirectoryError):
        store.list_dir("run.json")
