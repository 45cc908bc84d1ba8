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


@pytest.mark.parametrize("where", ["local", "s3"])
def test_a_streamed_write_replaces_the_file_whole_or_leaves_it_as_it_was(where, tmp_path, s3_server):
    """`atomic_writer`: what was written appears at once; a writer that fails leaves the old content and
    no temp file, on local disk and on S3 (where the file goes up in parts above boto3's 8 MiB threshold)."""
    if where == "s3":
        import boto3

        boto3.client("s3", endpoint_url=s3_server).create_bucket(Bucket="streamed")
        store = RunStore.open("s3://streamed/exports")
    else:
        store = RunStore.open(str(tmp_path / "exports"))
    store.write_bytes_atomic("labels.json", b"old")
    chunk = bytes(range(256)) * 4096  # 1 MiB
    with store.atomic_writer("labels.json") as f:
        for _ in range(12):
            f.write(chunk)
        assert store.read_bytes("labels.json") == b"old"  # nothing shows before the writer is done
    assert store.read_bytes("labels.json") == chunk * 12
    with pytest.raises(RuntimeError), store.atomic_writer("labels.json") as f:
        f.write(b"half")
        raise RuntimeError("the export failed half-way")
    assert store.read_bytes("labels.json") == chunk * 12
    assert store.list_dir("") == ["labels.json"]
