"""A folder holding every kind of bad or unusual image: each is labeled upright or recorded with its reason."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import duckdb
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from oval.cli.main import app

runner = CliRunner()


def _png_header_only(width: int, height: int) -> bytes:
    """A PNG that declares a huge size (a decompression bomb) but carries almost no data."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0")) + chunk(b"IEND", b"")


def _save(img: Image.Image, path: Path, fmt: str, **kw) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, fmt, **kw)


@pytest.fixture(scope="module")
def bad_folder(demo_root, tmp_path_factory) -> Path:
    src = sorted(Path(demo_root, "images").rglob("*.png"))
    upright = [Image.open(p).convert("RGB") for p in src[:4]]
    root = tmp_path_factory.mktemp("bad")
    _save(upright[0], root / "good" / "plain.png", "PNG")
    _save(upright[1], root / "ünïcode dir" / "with space ß.png", "PNG")
    (root / "bad").mkdir()
    (root / "bad" / "empty.jpg").write_bytes(b"")
    buf = io.BytesIO()
    upright[2].save(buf, "JPEG", quality=95)
    (root / "bad" / "truncated.jpg").write_bytes(buf.getvalue()[: len(buf.getvalue()) // 2])
    (root / "bad" / "not_an_image.jpg").write_bytes(b"<html>this is a web page, not a JPEG</html>")
    (root / "bad" / "bomb.png").write_bytes(_png_header_only(40_000, 40_000))
    odd = root / "odd"
    _save(upright[2].convert("L"), odd / "gray.png", "PNG")
    g16 = (np.asarray(upright[2].convert("L"), np.uint16) * 257).astype(np.uint16)
    _save(Image.fromarray(g16), odd / "gray16.png", "PNG")
    rgba = upright[3].convert("RGBA")
    rgba.putalpha(255)
    _save(rgba, odd / "rgba.png", "PNG")
    _save(upright[3].quantize(colors=256, dither=Image.Dither.NONE), odd / "palette.png", "PNG")
    _save(upright[3].convert("CMYK"), odd / "cmyk.jpg", "JPEG", quality=98)
    # Stored rotated, with EXIF orientation 6 ("rotate 90 CW to view"): the upright image is upright[0].
    exif = Image.Exif()
    exif[0x0112] = 6
    _save(upright[0].transpose(Image.Transpose.ROTATE_90), odd / "rotated.jpg", "JPEG", quality=98, exif=exif)
    return root


@pytest.fixture(scope="module")
def bad_run(ray_session, bad_folder, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("badrun") / "run"
    result = runner.invoke(app, ["label", "folder", "--root", str(bad_folder), "--run-dir", str(run_dir)])
    return run_dir, result


def _q(sql: str) -> list[tuple]:
    return duckdb.sql(sql).fetchall()


def test_each_bad_file_is_an_error_with_its_reason(bad_run):
    run_dir, result = bad_run
    errors = dict(
        (path, (kind, message))
        for path, kind, message in _q(f"select image_path, error_kind, message from '{run_dir}/errors/*/*.parquet'")
    )
    assert {p: k for p, (k, _) in errors.items()} == {
        "bad/empty.jpg": "empty",
        "bad/truncated.jpg": "corrupt",
        "bad/not_an_image.jpg": "not_an_image",
        "bad/bomb.png": "decompression_bomb",
    }
    assert all(message.startswith(path + ":") for path, (_, message) in errors.items())
    assert "truncated" in errors["bad/truncated.jpg"][1] and "1600000000 pixels" in errors["bad/bomb.png"][1]
    # 4 of 12 images failed, above the 5% threshold: the run says so and exits non-zero, having labeled the rest.
    assert result.exit_code == 1 and "4 of 12 images failed" in result.output


def test_every_other_image_is_labeled_upright(bad_run):
    run_dir, _ = bad_run
    labeled = dict(_q(f"select image_path, count(*) from '{run_dir}/annotations/*.parquet' group by 1 order by 1"))
    for path in ("good/plain.png", "ünïcode dir/with space ß.png", "odd/rgba.png", "odd/palette.png", "odd/cmyk.jpg"):
        assert labeled.get(path, 0) > 0, path
    sizes = set(_q(f"select distinct width, height from '{run_dir}/annotations/*.parquet'"))
    assert sizes == {(640, 480)}  # the EXIF-rotated JPEG is labeled in its upright size
    anchors = {
        path: sorted(
            _q(f"select anchor_x, anchor_y from '{run_dir}/annotations/*.parquet' where image_path = '{path}'")
        )
        for path in ("good/plain.png", "odd/rotated.jpg")
    }
    assert anchors["odd/rotated.jpg"], "the rotated image found no objects"
    # Same objects at the same upright positions (JPEG noise may shift an anchor by a few units).
    for x, y in anchors["odd/rotated.jpg"]:
        assert min(abs(x - a) + abs(y - b) for a, b in anchors["good/plain.png"]) <= 20
