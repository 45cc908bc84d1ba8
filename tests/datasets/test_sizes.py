"""Frame sizes from image headers: upright, only for whole files that lack them, unknown when unreadable."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from oval.datasets.sizes import fill_sizes, header_size


def _jpeg(width: int, height: int, orientation: int | None = None, app_bytes: int = 0) -> bytes:
    img = Image.fromarray(np.zeros((height, width, 3), np.uint8))
    buf = io.BytesIO()
    exif = Image.Exif()
    if orientation is not None:
        exif[0x0112] = orientation
    # A large ICC profile is written as APP2 segments before the frame header, like real camera files.
    icc = b"\0" * app_bytes if app_bytes else None
    img.save(buf, "JPEG", exif=exif.tobytes(), **({"icc_profile": icc} if icc else {}))
    return buf.getvalue()


def test_header_size_reads_png_and_jpeg_and_turns_exif_rotations_upright():
    png = io.BytesIO()
    noise = np.random.default_rng(0).integers(0, 255, (480, 640, 3), np.uint8)  # incompressible: ~900 KB
    Image.fromarray(noise).save(png, "PNG")
    assert header_size(png.getvalue()[:16384]) == (640, 480)  # IHDR is in the first 33 bytes
    png = io.BytesIO()
    exif = Image.Exif()
    exif[0x0112] = 6
    Image.fromarray(noise).save(png, "PNG", exif=exif.tobytes())  # an eXIf chunk before the pixels
    assert header_size(png.getvalue()[:16384]) == (480, 640)
    assert header_size(_jpeg(40, 30)) == (40, 30)
    assert header_size(_jpeg(40, 30, orientation=6)) == (30, 40)  # rotated 90 degrees: upright is 30 wide
    assert header_size(_jpeg(40, 30, orientation=3)) == (40, 30)  # rotated 180 degrees: same shape
    assert header_size(b"not an image") is None
    assert header_size(b"") is None


def test_fill_sizes_sets_only_what_is_missing(tmp_path):
    (tmp_path / "a.jpg").write_bytes(_jpeg(64, 48, orientation=8))
    (tmp_path / "big.jpg").write_bytes(_jpeg(50, 20, app_bytes=100_000))  # frame header past the first 16 KB
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8 truncated")
    frames = [
        {"image_path": "a.jpg", "width": None, "height": None, "byte_offset": None},
        {"image_path": "big.jpg", "width": None, "height": None, "byte_offset": None},
        {"image_path": "bad.jpg", "width": None, "height": None, "byte_offset": None},
        {"image_path": "missing.jpg", "width": None, "height": None, "byte_offset": None},
        {"image_path": "a.jpg", "width": 7, "height": 5, "byte_offset": None},  # the index said so: kept
        {"image_path": "scene.sens", "width": None, "height": None, "byte_offset": 100},  # inside a container
    ]
    fill_sizes(str(tmp_path), frames)
    assert [(f["width"], f["height"]) for f in frames] == [
        (48, 64),
        (50, 20),
        (None, None),
        (None, None),
        (7, 5),
        (None, None),
    ]


def test_fill_sizes_does_not_read_through_a_symlink_out_of_the_root(tmp_path):
    (tmp_path / "outside.jpg").write_bytes(_jpeg(64, 48))
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "link.jpg").symlink_to(tmp_path / "outside.jpg")
    frames = [{"image_path": "link.jpg", "width": None, "height": None, "byte_offset": None}]
    fill_sizes(str(tmp_path / "root"), frames)
    assert frames[0]["width"] is None
    fill_sizes(str(tmp_path / "root"), frames, allow_outside_root=True)
    assert (frames[0]["width"], frames[0]["height"]) == (64, 48)


def test_committing_unchanged_frame_shards_reads_no_headers(tmp_path):
    import duckdb

    from oval.config import RunConfig
    from oval.datasets.listing import frame_table
    from oval.pipeline.fingerprint import stage_fingerprints
    from oval.pipeline.frames import commit_frames
    from oval.rundir import RunStore

    root = tmp_path / "imgs"
    root.mkdir()
    for k in range(3):
        (root / f"{k}.jpg").write_bytes(_jpeg(40 + k, 30))
    run = RunConfig(dataset="folder", root=str(root), run_dir=str(tmp_path / "run"), shard_size=2)
    store, fps = RunStore.open(run.run_dir), stage_fingerprints(run)
    commit_frames(store, run, frame_table(run), fps["frames"])
    (root / "0.jpg").write_bytes(_jpeg(99, 99))  # same path, new header: only a re-read would see it
    (root / "3.jpg").write_bytes(_jpeg(50, 20))  # a new frame: its shard is new, so its header is read
    commit_frames(store, run, frame_table(run), fps["frames"])
    sizes = duckdb.sql(f"select image_path, width, height from '{run.run_dir}/frames/*.parquet' order by 1")
    assert sizes.fetchall() == [("0.jpg", 40, 30), ("1.jpg", 41, 30), ("2.jpg", 42, 30), ("3.jpg", 50, 20)]
