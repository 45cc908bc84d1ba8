import io

import numpy as np
import pytest
from PIL import Image

from oval.imaging import ImageDecodeError, decode_image


def _encode(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, fmt, **kw)
    return buf.getvalue()


def test_empty_truncated_and_non_image_files_are_typed_errors_naming_the_file():
    rgb = Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8))
    jpeg = _encode(rgb, "JPEG")
    cases = {"empty": b"", "corrupt": jpeg[: len(jpeg) // 2], "not_an_image": b"hello, not an image"}
    for kind, data in cases.items():
        with pytest.raises(ImageDecodeError) as err:
            decode_image(data, "dir with space/ß.jpg")
        assert err.value.kind == kind and "dir with space/ß.jpg" in str(err.value)


def test_modes_become_rgb_without_losing_content():
    gray16 = Image.fromarray(np.array([[1000, 40000]], dtype=np.uint16))
    out = decode_image(_encode(gray16, "PNG"), "g16.png")
    assert out.shape == (1, 2, 3) and out[0, 0, 0] < out[0, 1, 0]  # not both clipped to white
    rgba = Image.new("RGBA", (2, 1), (255, 0, 0, 0))
    assert decode_image(_encode(rgba, "PNG"), "a.png")[0, 0].tolist() == [
        128,
        128,
        128,
    ]  # transparent -> grey, not black
    cmyk = Image.new("CMYK", (4, 4), (0, 255, 255, 0))
    assert decode_image(_encode(cmyk, "JPEG"), "c.jpg")[0, 0, 0] > 200


def test_exif_rotation_gives_the_upright_image():
    img = Image.new("RGB", (40, 20), (0, 0, 255))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    out = decode_image(_encode(img, "JPEG", exif=exif), "r.jpg")
    assert out.shape[:2] == (40, 20)


@pytest.mark.parametrize(
    ("image", "fmt"),
    [
        (Image.new("RGB", (6, 4), (10, 20, 30)), "JPEG"),
        (Image.fromarray(np.array([[1000, 40000]], dtype=np.uint16)), "PNG"),
        (Image.new("RGBA", (3, 2), (255, 0, 0, 90)), "PNG"),
        (Image.new("L", (5, 5), 77), "PNG"),
    ],
)
def test_every_decoded_frame_is_read_only_so_stages_that_share_it_cannot_change_it(image, fmt):
    out = decode_image(_encode(image, fmt), f"x.{fmt.lower()}")
    assert out.dtype == np.uint8 and out.ndim == 3 and not out.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        out[0, 0, 0] = 1
