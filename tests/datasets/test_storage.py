"""A local dataset root's listing: what pyarrow lists, plus what only a disk has (links, loops, FIFOs)."""

from __future__ import annotations

import os

import cv2
import duckdb
import pyarrow as pa
import pyarrow.fs as pafs
import pytest

from oval.datasets import DatasetError, get_reader
from oval.datasets.storage import DataRoot
from tests.pipeline.serial import make_run, run_serial


def _pyarrow_files(root) -> list[str]:
    infos = pafs.LocalFileSystem().get_file_info(pafs.FileSelector(str(root), recursive=True))
    return sorted(i.path[len(str(root)) + 1 :] for i in infos if i.type == pafs.FileType.File)


def _touch(path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")


def test_a_plain_tree_lists_as_pyarrow_lists_it(tmp_path):
    for rel in ("a.jpg", ".hidden.png", "scene 1/color/frame-000001.jpg", "ünï/b c.jpeg", "x/y/z/deep.png"):
        _touch(tmp_path / rel)
    (tmp_path / "empty folder").mkdir()
    root = DataRoot.open(str(tmp_path))
    assert (
        root.list_files()
        == _pyarrow_files(tmp_path)
        == [
            ".hidden.png",
            "a.jpg",
            "scene 1/color/frame-000001.jpg",
            "x/y/z/deep.png",
            "ünï/b c.jpeg",
        ]
    )
    assert root.list_files("scene 1") == ["scene 1/color/frame-000001.jpg"]
    assert root.list_files("", recursive=False) == [".hidden.png", "a.jpg"]
    assert root.list_files("missing") == []
    with pytest.raises(DatasetError, match=r"a\.jpg: not a folder"):
        root.list_files("a.jpg")


def test_links_to_files_and_folders_are_followed(tmp_path):
    _touch(tmp_path / "elsewhere" / "s1" / "f.jpg")
    _touch(tmp_path / "elsewhere" / "g.jpg")
    _touch(tmp_path / "root" / "a.jpg")
    (tmp_path / "root" / "b.jpg").symlink_to(tmp_path / "elsewhere" / "g.jpg")
    (tmp_path / "root" / "scene").symlink_to(tmp_path / "elsewhere" / "s1", target_is_directory=True)
    files = DataRoot.open(str(tmp_path / "root")).list_files()
    assert files == _pyarrow_files(tmp_path / "root") == ["a.jpg", "b.jpg", "scene/f.jpg"]


def test_one_folder_or_file_under_two_names_is_an_error_naming_both(tmp_path):
    """pyarrow lists both names, and each copy would be labelled as another image (object ids differ, so
    reports and mixtures would count it twice)."""
    _touch(tmp_path / "elsewhere" / "s1" / "f.jpg")
    root = tmp_path / "root"
    _touch(root / "a.jpg")
    (root / "scene").symlink_to(tmp_path / "elsewhere" / "s1", target_is_directory=True)
    (root / "again").symlink_to(tmp_path / "elsewhere" / "s1", target_is_directory=True)
    assert _pyarrow_files(root) == ["a.jpg", "again/f.jpg", "scene/f.jpg"]
    with pytest.raises(DatasetError) as err:
        DataRoot.open(str(root)).list_files()
    assert str(err.value) == (
        f"{root}/again and {root}/scene are one folder (reached through a link), so each of its images would be "
        "listed twice, under both paths, and labelled as two images; remove the link, or give a root that holds "
        "the folder once"
    )
    (root / "again").unlink()
    (root / "latest").symlink_to("scene", target_is_directory=True)  # a link beside the folder it names
    with pytest.raises(DatasetError, match=r"/root/latest and .*/root/scene are one folder"):
        DataRoot.open(str(root)).list_files()
    (root / "latest").unlink()
    # Links to files: beside the target, to a file listed through a folder link, and two links to one file.
    (root / "b.jpg").symlink_to("a.jpg")
    (root / "sub").mkdir()
    (root / "sub" / "f-again.jpg").symlink_to(tmp_path / "elsewhere" / "s1" / "f.jpg")
    _touch(tmp_path / "elsewhere" / "g.jpg")
    (root / "sub" / "g1.jpg").symlink_to(tmp_path / "elsewhere" / "g.jpg")
    (root / "sub" / "g2.jpg").symlink_to(tmp_path / "elsewhere" / "g.jpg")
    with pytest.raises(DatasetError) as err:
        DataRoot.open(str(root)).list_files()
    assert str(err.value) == (
        f"{root}/a.jpg and {root}/b.jpg; {root}/scene/f.jpg and {root}/sub/f-again.jpg; {root}/sub/g1.jpg and "
        f"{root}/sub/g2.jpg: the same file under two names (through a link), and each copy would be labelled as "
        "another image; remove the link, or give a root that holds each image once"
    )
    for name in ("b.jpg", "sub/f-again.jpg", "sub/g2.jpg"):
        (root / name).unlink()
    assert DataRoot.open(str(root)).list_files() == ["a.jpg", "scene/f.jpg", "sub/g1.jpg"]


def test_a_dataset_reader_stops_on_a_folder_listed_twice(tmp_path, demo_images):
    root = tmp_path / "data"
    (root / "scene0").mkdir(parents=True)
    cv2.imwrite(str(root / "scene0" / "00000.png"), demo_images[0])
    (root / "latest").symlink_to("scene0", target_is_directory=True)
    with pytest.raises(DatasetError, match=r"data/latest and .*data/scene0 are one folder"):
        list(get_reader("folder").frames(str(root)))


def test_a_link_loop_is_an_error_naming_the_link(tmp_path):
    # pyarrow follows `latest -> .` until the system refuses the path: on Linux the image and 40 copies.
    _touch(tmp_path / "s0" / "f.jpg")
    (tmp_path / "s0" / "latest").symlink_to(".", target_is_directory=True)
    assert len([f for f in _pyarrow_files(tmp_path) if f.endswith("f.jpg")]) > 1
    with pytest.raises(DatasetError) as err:
        DataRoot.open(str(tmp_path)).list_files()
    assert str(err.value) == (
        f"{tmp_path}/s0/latest: leads back to {tmp_path}/s0, a folder it is inside of (a loop through a link), so "
        "listing it would list the same images again under ever longer paths; remove the link, or give a root that "
        "does not hold it"
    )
    # A loop through two links, each to the folder above the other's.
    (tmp_path / "s0" / "latest").unlink()
    _touch(tmp_path / "s1" / "g.jpg")
    (tmp_path / "s1" / "up").symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(DatasetError, match=r"s1/up: leads back to .*, a folder it is inside of"):
        DataRoot.open(str(tmp_path)).list_files()
    # A link above the root: the loop closes where the root comes round again, inside the link's target.
    root = tmp_path / "outer" / "root"
    _touch(root / "s2" / "h.jpg")
    (root / "s2" / "up").symlink_to(tmp_path / "outer", target_is_directory=True)
    with pytest.raises(DatasetError, match=r"root/s2/up/root: leads back to .*/outer/root, a folder it is inside"):
        DataRoot.open(str(root)).list_files()
    assert DataRoot.open(str(tmp_path / "s0")).list_files() == ["f.jpg"]  # a root without the link lists


def test_broken_links_are_listed_and_fifos_are_not(tmp_path):
    _touch(tmp_path / "a.jpg")
    (tmp_path / "gone.jpg").symlink_to(tmp_path / "deleted.jpg")
    (tmp_path / "gone-folder").symlink_to(tmp_path / "deleted", target_is_directory=True)
    os.mkfifo(tmp_path / "pipe.jpg")  # reading it would block the worker for ever
    assert _pyarrow_files(tmp_path) == ["a.jpg"]  # pyarrow drops the broken link without a word
    assert DataRoot.open(str(tmp_path)).list_files() == ["a.jpg", "gone-folder", "gone.jpg"]


def test_a_broken_link_fails_its_image_and_the_run_labels_the_rest(tmp_path, demo_images):
    root = tmp_path / "data"
    root.mkdir()
    cv2.imwrite(str(root / "ok.png"), demo_images[0])
    (root / "gone.png").symlink_to("moved/away.png")
    assert [f["image_path"] for f in get_reader("folder").frames(str(root))] == ["gone.png", "ok.png"]
    run_serial(make_run(tmp_path / "run", str(root), dataset="folder", limit=None))
    errors = duckdb.sql(f"select image_path, error_kind, message from '{tmp_path}/run/errors/*/*.parquet'").fetchall()
    assert errors == [("gone.png", "unreadable", "gone.png: a link to moved/away.png, which does not exist")]
    ((labeled,),) = duckdb.sql(f"select count(*) from '{tmp_path}/run/annotations/*.parquet'").fetchall()
    assert labeled > 0


def test_a_file_name_that_is_not_utf8_is_an_error_naming_it(tmp_path):
    _touch(tmp_path / "ok.jpg")
    for name in (b"caf\xe9.jpg", b"d\xe9j\xe0/x.jpg"):  # Latin-1 names, as an old archive unpacks them
        path = os.fsencode(tmp_path) + b"/" + name
        os.makedirs(os.path.dirname(path), exist_ok=True)
        open(path, "wb").close()
    with pytest.raises(DatasetError) as err:
        DataRoot.open(str(tmp_path)).list_files()
    assert str(err.value) == (
        f"{tmp_path}/caf\\xe9.jpg, {tmp_path}/d\\xe9j\\xe0: not a UTF-8 file name, which OVAL's tables cannot "
        f"store; rename them (for example `convmv -r -f latin1 -t utf8 --notest {tmp_path}`)"
    )


def test_object_keys_the_storage_client_cannot_read_are_an_error_naming_them(s3_server):
    """On S3 a doubled '/' (an upload script's 'prefix/' + '/name') or a '.' component is a key pyarrow lists
    but cannot open ('Empty path component', 'Path does not exist'): its image could never be labelled."""
    import boto3

    client = boto3.client("s3")
    client.create_bucket(Bucket="odd-keys")
    for key in ("data/ok.png", "data/s0/", "data/s0/b c.png", "data/ü/ä.png"):
        client.put_object(Bucket="odd-keys", Key=key, Body=b"" if key.endswith("/") else b"x")
    root = DataRoot.open("s3://odd-keys/data")
    assert root.list_files() == ["ok.png", "s0/b c.png", "ü/ä.png"]  # a console's folder object is no file
    for key in ("data//dbl.png", "data/s2/./dot.png"):
        client.put_object(Bucket="odd-keys", Key=key, Body=b"x")
    with pytest.raises(DatasetError) as err:
        root.list_files()
    assert str(err.value) == (
        "s3://odd-keys/data//dbl.png, s3://odd-keys/data/s2/./dot.png: object keys with an empty, '.' or '..' path "
        "component (such as a doubled '/'), which the storage client lists but cannot read; rename them (for "
        "example `aws s3 mv 's3://odd-keys/data//dbl.png' 's3://odd-keys/data/dbl.png'`)"
    )
    with pytest.raises(pa.ArrowInvalid, match="Empty path component"):  # why: pyarrow's own refusal
        root.fs.open_input_stream("odd-keys/data//dbl.png")
