"""Each reader on a fixture in its dataset's real layout: exactly which frames, their provenance, their pixels."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from oval.config import RunConfig
from oval.datasets import DatasetError, get_reader, image_root
from oval.datasets.listing import list_frames
from oval.datasets.scannet import read_sens_index
from oval.datasets.storage import DataRoot
from oval.imaging import read_image
from oval.sharding import assign_shards

from .fixtures import jpeg, pose_at, write_json, write_sens


def _frames(name: str, root) -> list[dict]:
    return list(get_reader(name).frames(str(root)))


def _run(name: str, root, **kw) -> RunConfig:
    return RunConfig(dataset=name, root=str(root), run_dir="/tmp/unused", **kw)


def test_scannet_sens_frames_are_read_in_place_with_pose_and_intrinsics(tmp_path, demo_images):
    images = demo_images[:3]
    offsets = write_sens(
        tmp_path / "scans" / "scene0001_00" / "scene0001_00.sens", images, [pose_at(x) for x in (0, 0.1, 1)]
    )
    write_sens(tmp_path / "scans_test" / "scene0707_00" / "scene0707_00.sens", images[:1], [pose_at(0)])
    frames = _frames("scannet", tmp_path)
    assert [(f["scene"], f["frame_index"], f["split"]) for f in frames] == [
        ("scene0001_00", 0, "trainval"),
        ("scene0001_00", 1, "trainval"),
        ("scene0001_00", 2, "trainval"),
        ("scene0707_00", 0, "test"),
    ]
    f = frames[1]
    assert f["image_path"] == "scans/scene0001_00/scene0001_00.sens" and f["byte_offset"] == offsets[1]
    assert (
        (f["width"], f["height"]) == (640, 480) and f["intrinsics"][0] == 577.0 and f["pose"][3] == pytest.approx(0.1)
    )
    assert len({x["image_id"] for x in frames}) == 4  # one id per frame, though they share a file
    pixels = read_image(str(tmp_path), f["image_path"], f["byte_offset"], f["byte_length"])
    assert np.abs(pixels.astype(int) - images[1].astype(int)).mean() < 3  # the JPEG inside the .sens


def test_scannet_subsampling_and_shipped_test_scene_exclusion(tmp_path, demo_images):
    poses = [pose_at(x) for x in (0, 0.1, 0.2, 0.6, 0.7, 1.3)]
    write_sens(tmp_path / "scans" / "scene0001_00" / "scene0001_00.sens", [demo_images[0]] * 6, poses)
    write_sens(tmp_path / "scans_test" / "scene0707_00" / "scene0707_00.sens", [demo_images[0]], [pose_at(0)])
    assert [f["frame_index"] for f in list_frames(_run("scannet", tmp_path))] == [0, 1, 2, 3, 4, 5]  # 0707 excluded
    assert [f["frame_index"] for f in list_frames(_run("scannet", tmp_path, frame_step=2))] == [0, 2, 4]
    assert [f["frame_index"] for f in list_frames(_run("scannet", tmp_path, min_travel=0.5))] == [0, 3, 5]
    kept = list_frames(_run("scannet", tmp_path, exclude_defaults=False))
    assert {f["scene"] for f in kept} == {"scene0001_00", "scene0707_00"}
    (tmp_path / "scannetv2_val.txt").write_text("scene0001_00\n")  # a split file in the root is honoured
    with pytest.raises(DatasetError, match="no frames"):
        list_frames(_run("scannet", tmp_path))


def test_a_truncated_sens_file_is_a_clear_error(tmp_path, demo_images):
    path = tmp_path / "scans" / "scene0002_00" / "scene0002_00.sens"
    write_sens(path, demo_images[:2], [pose_at(0), pose_at(1)])
    path.write_bytes(path.read_bytes()[:-5000])
    with pytest.raises(DatasetError, match="scene0002_00.sens: truncated"):
        read_sens_index(DataRoot.open(str(tmp_path)), "scans/scene0002_00/scene0002_00.sens")


def test_scannet_exported_layout(tmp_path, demo_images):
    scene = tmp_path / "scene0003_00"
    for i in (0, 20):
        (scene / "color").mkdir(parents=True, exist_ok=True)
        (scene / "color" / f"{i}.jpg").write_bytes(jpeg(demo_images[0]))
        (scene / "pose").mkdir(exist_ok=True)
        (scene / "pose" / f"{i}.txt").write_text(f"1 0 0 {i}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (scene / "intrinsic").mkdir()
    (scene / "intrinsic" / "intrinsic_color.txt").write_text("1170 0 640 0\n0 1170 480 0\n0 0 1 0\n0 0 0 1\n")
    frames = _frames("scannet", tmp_path)
    assert [(f["scene"], f["frame_index"], f["pose"][3]) for f in frames] == [
        ("scene0003_00", 0, 0.0),
        ("scene0003_00", 20, 20.0),
    ]
    assert frames[0]["intrinsics"][:3] == [1170.0, 0.0, 640.0]


def test_coco_reads_the_index_where_present_and_the_folder_otherwise(tmp_path, demo_images):
    for split, names in (
        ("val2017", ["000000000139.jpg", "000000000285.jpg"]),
        ("unlabeled2017", ["000000000008.jpg"]),
    ):
        (tmp_path / split).mkdir()
        for n in names:
            (tmp_path / split / n).write_bytes(jpeg(demo_images[0]))
    index = {
        "images": [
            {"id": 285, "file_name": "000000000285.jpg", "width": 640, "height": 480},
            {"id": 139, "file_name": "000000000139.jpg", "width": 640, "height": 480},
        ],
        "annotations": [{"image_id": 139, "bbox": [1, 2, 3, 4], "category_id": 1}],
    }
    write_json(tmp_path / "annotations" / "instances_val2017.json", index)
    frames = _frames("coco", tmp_path)
    assert [(f["image_path"], f["split"], f["width"]) for f in frames] == [
        ("val2017/000000000139.jpg", "val2017", 640),
        ("val2017/000000000285.jpg", "val2017", 640),
        ("unlabeled2017/000000000008.jpg", "unlabeled2017", None),
    ]
    (tmp_path / "annotations" / "instances_val2017.json").write_text("{not json")
    with pytest.raises(DatasetError, match="instances_val2017.json: unreadable COCO index"):
        _frames("coco", tmp_path)


def _nuscenes_tables(root, version: str) -> None:
    v = root / version
    write_json(
        v / "sensor.json",
        [
            {"token": "s1", "channel": "CAM_FRONT", "modality": "camera"},
            {"token": "s2", "channel": "CAM_BACK", "modality": "camera"},
            {"token": "s3", "channel": "LIDAR_TOP", "modality": "lidar"},
        ],
    )
    write_json(
        v / "calibrated_sensor.json",
        [
            {
                "token": c,
                "sensor_token": s,
                "translation": [1.0, 0, 1.5],
                "rotation": [1.0, 0, 0, 0],
                "camera_intrinsic": [[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1]] if s != "s3" else [],
            }
            for c, s in (("c1", "s1"), ("c2", "s2"), ("c3", "s3"))
        ],
    )
    write_json(v / "sample.json", [{"token": "a", "scene_token": "sc", "log_token": "lg"}])
    write_json(v / "scene.json", [{"token": "sc", "name": "scene-0061"}])
    write_json(v / "log.json", [{"token": "lg", "logfile": "n015-2018-07-18-11-07-57+0800"}])
    write_json(v / "ego_pose.json", [{"token": "e", "translation": [10.0, 20.0, 0.0], "rotation": [1.0, 0, 0, 0]}])
    rows = [
        ("samples/CAM_FRONT/f.jpg", "c1", True, "jpg"),
        ("samples/CAM_BACK/b.jpg", "c2", True, "jpg"),
        ("sweeps/CAM_FRONT/sweep.jpg", "c1", False, "jpg"),
        ("samples/LIDAR_TOP/l.pcd.bin", "c3", True, "pcd"),
    ]
    write_json(
        v / "sample_data.json",
        [
            {
                "token": f"t{i}",
                "sample_token": "a",
                "ego_pose_token": "e",
                "calibrated_sensor_token": c,
                "filename": fn,
                "fileformat": ff,
                "is_key_frame": key,
                "width": 1600,
                "height": 900,
            }
            for i, (fn, c, key, ff) in enumerate(rows)
        ],
    )


def test_nuscenes_keyframe_cameras_with_scene_channel_and_pose(tmp_path):
    _nuscenes_tables(tmp_path, "v1.0-mini")
    frames = _frames("nuscenes", tmp_path)
    assert [(f["image_path"], f["camera"], f["scene"]) for f in frames] == [
        ("samples/CAM_BACK/b.jpg", "CAM_BACK", "scene-0061"),
        ("samples/CAM_FRONT/f.jpg", "CAM_FRONT", "scene-0061"),
    ]
    f = frames[1]
    assert (f["width"], f["height"], f["split"]) == (1600, 900, "v1.0-mini") and f["intrinsics"][0] == 1266.4
    assert f["pose"][3] == 11.0 and f["pose"][7] == 20.0 and f["pose"][11] == 1.5  # ego pose x sensor offset
    nuimages = _frames("nuimages", tmp_path)
    assert {f["scene"] for f in nuimages} == {"n015-2018-07-18-11-07-57+0800"}


def test_rendered_frames_skip_depth_and_exclude_hm3d_evaluation_scenes(tmp_path, demo_images):
    for rel in (
        "train/00001-abcDEF/rgb/0001.png",
        "train/00001-abcDEF/rgb/0002.png",
        "train/00001-abcDEF/depth/0001.png",
        "val/00800-TEEsav/rgb/0001.png",
    ):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tmp_path / rel), demo_images[0])
    frames = _frames("hm3d", tmp_path)
    assert [(f["split"], f["scene"], f["frame_index"]) for f in frames] == [
        ("train", "00001-abcDEF", 1),
        ("train", "00001-abcDEF", 2),
        ("val", "00800-TEEsav", 1),
    ]
    assert {f["scene"] for f in list_frames(_run("hm3d", tmp_path))} == {"00001-abcDEF"}


def test_shipped_lists_hold_the_official_evaluation_splits(tmp_path, demo_images):
    # Matterport3D: val house 2azQ1b91cZZ and test house 2t7WUuJeko7 are out, train house 17DRP5sb8fy stays.
    for house in ("17DRP5sb8fy", "2azQ1b91cZZ", "2t7WUuJeko7"):
        (tmp_path / "mp" / house / "color").mkdir(parents=True)
        cv2.imwrite(str(tmp_path / "mp" / house / "color" / "0.jpg"), demo_images[0])
    assert {f["scene"] for f in list_frames(_run("matterport3d", tmp_path / "mp"))} == {"17DRP5sb8fy"}
    # ScanNet: scene0011_00 and scene0685_02 are in the official val split, scene0000_00 is a train scan.
    for scene in ("scene0000_00", "scene0011_00", "scene0685_02"):
        write_sens(tmp_path / "sn" / "scans" / scene / f"{scene}.sens", [demo_images[0]], [pose_at(0)])
    assert {f["scene"] for f in list_frames(_run("scannet", tmp_path / "sn"))} == {"scene0000_00"}
    from oval.datasets.exclusions import shipped

    assert len(shipped("scannet")) == 100 + 312 and len(shipped("matterport3d")) == 11 + 18


def test_folder_glob_and_object_storage_uris(tmp_path, demo_images):
    for rel in ("a/x.png", "a/y.jpg", "b/z.png"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tmp_path / rel), demo_images[0])
    assert [f["image_path"] for f in _frames("folder", f"{tmp_path}/**/*.png")] == ["a/x.png", "b/z.png"]
    uri = f"file://{tmp_path}"
    frames = _frames("folder", uri)  # the pyarrow filesystem path a cluster uses for s3://
    assert [f["image_path"] for f in frames] == ["a/x.png", "a/y.jpg", "b/z.png"]
    assert read_image(image_root("folder", uri), frames[0]["image_path"]).shape == (480, 640, 3)


def test_the_frame_listing_streams_in_batches_without_losing_order(tmp_path, demo_images, monkeypatch):
    import oval.datasets.listing as listing

    for k in range(7):
        (tmp_path / f"s{k % 2}").mkdir(exist_ok=True)
        cv2.imwrite(str(tmp_path / f"s{k % 2}" / f"{k}.png"), demo_images[0])
    listed = [f["image_path"] for f in _frames("folder", tmp_path)]
    monkeypatch.setattr(listing, "FRAME_BATCH", 2)  # 7 frames: three full batches and a partial one
    table = listing.frame_table(_run("folder", tmp_path))
    assert table.column("image_path").to_pylist() == listed
    assert table.schema == listing.to_table(listing.FrameRow, []).schema
    # Filters stream too: every 2nd frame of each scene, then the first 3 of those.
    stepped = listing.frame_table(_run("folder", tmp_path, frame_step=2, limit=3))
    assert stepped.column("image_path").to_pylist() == ["s0/0.png", "s0/4.png", "s1/1.png"]


def test_manifest_paths_are_relative_and_checked(tmp_path, demo_images):
    (tmp_path / "imgs").mkdir()
    cv2.imwrite(str(tmp_path / "imgs" / "one.png"), demo_images[0])
    manifest = tmp_path / "list.csv"
    with manifest.open("w", newline="") as f:
        csv.writer(f).writerows([["image_path", "scene", "frame_index"], ["imgs/one.png", "s1", "3"]])
    (frame,) = _frames("manifest", manifest)
    assert (frame["image_path"], frame["scene"], frame["frame_index"]) == ("imgs/one.png", "s1", 3)
    assert image_root("manifest", str(manifest)) == str(tmp_path)
    with manifest.open("a", newline="") as f:
        csv.writer(f).writerows([["../etc/passwd", "", ""], ["/abs/path.png", "", ""]])
    with pytest.raises(DatasetError, match=r"list.csv: 2 bad row\(s\): row 3: image_path '../etc/passwd'"):
        _frames("manifest", manifest)


def test_a_manifest_written_on_windows_is_refused_with_the_path_to_write(tmp_path):
    """Backslashes are shown as written (repr would double them), with the path in forward slashes."""
    manifest = tmp_path / "list.csv"
    manifest.write_bytes(b"image_path\r\nimgs\\s1\\a.png\r\nC:\\data\\x.png\r\nimgs\\..\\x.png\r\n")
    with pytest.raises(DatasetError) as err:
        _frames("manifest", manifest)
    assert str(err.value) == (
        f"{manifest}: 3 bad row(s): row 2: image_path 'imgs\\s1\\a.png' is written with backslashes (a Windows "
        "path); write it with forward slashes, as 'imgs/s1/a.png'; row 3: image_path 'C:\\data\\x.png' must be a "
        f"relative path inside {tmp_path}; row 4: image_path 'imgs\\..\\x.png' must be a relative path inside "
        f"{tmp_path}"
    )


def test_a_path_with_a_space_at_its_end_fails_its_image_saying_so(tmp_path, demo_images):
    from oval.imaging import ImageDecodeError, read_image

    cv2.imwrite(str(tmp_path / "a.png"), demo_images[0])
    with pytest.raises(ImageDecodeError) as err:
        read_image(str(tmp_path), "a.png ")
    assert (err.value.kind, str(err.value)) == (
        "unreadable",
        "a.png : No such file or directory; the path has a space at its start or end",
    )
    with pytest.raises(ImageDecodeError, match=r"^b.png: No such file or directory$"):
        read_image(str(tmp_path), "b.png")


def test_an_image_a_manifest_lists_twice_is_an_error_naming_it(tmp_path, demo_images):
    cv2.imwrite(str(tmp_path / "a.png"), demo_images[0])
    cv2.imwrite(str(tmp_path / "b.png"), demo_images[1])
    manifest = tmp_path / "list.csv"
    # Excel's CSV: a byte-order mark and CRLF line ends; a repeated row; b.png spelled a second way.
    manifest.write_bytes(b"\xef\xbb\xbfimage_path\r\na.png\r\nb.png\r\na.png\r\n./b.png\r\n")
    with pytest.raises(DatasetError) as err:
        list_frames(_run("manifest", manifest))
    assert str(err.value) == (
        f"dataset 'manifest': 2 image(s) listed more than once under {manifest}: 'a.png' (2 rows); 'b.png' (2 rows: "
        "'b.png', './b.png'). Each copy would be labelled as another image (its objects counted again in every "
        "report and mixture): list each image once"
    )
    manifest.write_bytes(b"image_path\na.png\n./b.png\n")  # one spelling each: labelled as written
    assert [f["image_path"] for f in list_frames(_run("manifest", manifest))] == ["a.png", "./b.png"]


def test_the_frames_of_one_container_file_are_not_repeats():
    import pyarrow as pa

    from oval.datasets.listing import repeated_images

    sens = pa.table({"image_path": ["s/s.sens"] * 3, "byte_offset": pa.array([100, 200, 300], pa.int64())})
    assert repeated_images(sens) == []
    again = pa.table({"image_path": ["s/s.sens", "s//s.sens"], "byte_offset": pa.array([100, 100], pa.int64())})
    assert repeated_images(again) == ["'s/s.sens' (2 rows: 's/s.sens', 's//s.sens')"]


def test_shards_are_stable_when_frames_are_added():
    ids = ["c1", "c2", "c3", "d1"]
    first = assign_shards(ids, {}, 2)
    assert first == [[0, 1], [2, 3]]
    existing = {s: [ids[i] for i in shard] for s, shard in enumerate(first)}
    grown = ["a1", "a2", "c1", "c2", "c3", "d1", "d2"]
    assert [[grown[i] for i in s] for s in assign_shards(grown, existing, 2)] == [
        ["c1", "c2"],
        ["c3", "d1"],
        ["a1", "a2"],
        ["d2"],
    ]


def test_a_killed_first_run_s_holes_are_filled_back_to_the_fresh_split():
    ids = [f"f{i:02d}" for i in range(16)]
    fresh = assign_shards(ids, {}, 4)
    # Frame shards are committed from a thread pool: a kill can leave shard 2 alone on disk.
    only_two = {2: [ids[i] for i in fresh[2]]}
    assert assign_shards(ids, only_two, 4) == fresh
    assert assign_shards(ids, {1: [ids[i] for i in fresh[1]], 3: [ids[i] for i in fresh[3]]}, 4) == fresh
    # Fewer new frames than holes: the hole left over is empty (the caller skips it), the kept shard stays.
    assert assign_shards(ids[8:12], only_two, 4) == [[], [], [0, 1, 2, 3]]
    assert assign_shards(ids[8:14], only_two, 4) == [[4, 5], [], [0, 1, 2, 3]]


def test_a_folder_says_which_images_it_skips_for_their_format(tmp_path, demo_images):
    """A phone's HEIC photos beside JPEGs: left out of the run, so the listing says so, with a count per format."""
    from oval.datasets.listing import frame_table

    (tmp_path / "s1").mkdir()
    cv2.imwrite(str(tmp_path / "s1" / "a.png"), demo_images[0])
    for name in ("s1/IMG_0001.HEIC", "s1/IMG_0002.HEIC", "anim.gif", "notes.txt", "s1/depth.npy"):
        (tmp_path / name).write_bytes(b"not decoded")
    notes: list[str] = []
    table = frame_table(_run("folder", tmp_path), notes.append)
    assert table.column("image_path").to_pylist() == ["s1/a.png"]
    assert notes == [
        f"skipped 3 image(s) in formats OVAL does not decode (.heic 2, .gif 1), e.g. {tmp_path}/anim.gif; convert "
        "them to JPEG or PNG to label them"
    ]
    # A glob names the files wanted: the others are not skipped images.
    notes.clear()
    frame_table(_run("folder", f"{tmp_path}/**/*.png"), notes.append)
    assert notes == []
    (tmp_path / "s1" / "a.png").unlink()
    with pytest.raises(DatasetError) as err:
        _frames("folder", tmp_path)
    assert str(err.value) == (
        f"dataset 'folder': no images under {tmp_path} (skipped 3 image(s) in formats OVAL does not decode (.heic 2, "
        f".gif 1), e.g. {tmp_path}/anim.gif; convert them to JPEG or PNG to label them)"
    )
