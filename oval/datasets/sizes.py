"""Width and height of frames whose dataset index does not give them, from the image header alone.

Folder-type readers (folders, globs, manifests, rendered sets, COCO without its JSON) list paths only.
Their sizes are read when a frame shard is committed, from the first bytes of each file: enough for the
header (PNG's IHDR, JPEG's SOF after its APP segments), never the pixels. Sizes are upright, as the stages
see the image: EXIF orientations 5-8 swap width and height. A file whose header cannot be read keeps null
sizes here; decoding it later fails as a per-record error with its reason.
"""

from __future__ import annotations

import io
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from PIL import Image

from oval.datasets.storage import DataRoot
from oval.paths import UnsafePath, resolve_inside

# Most headers fit in the first 16 KB; JPEG APP segments (EXIF thumbnails, ICC profiles, 64 KB each at
# most) can push the frame header further, so a header not found there is looked for in the first 256 KB.
HEADER_READS = (16 * 1024, 256 * 1024)
ROTATED = {5, 6, 7, 8}  # EXIF orientations that turn the image by 90 degrees
THREADS = 16  # header reads are I/O bound (object storage round trips), not CPU bound


def header_size(head: bytes) -> tuple[int, int] | None:
    """Upright (width, height) from an image's first bytes, or None when they do not say."""
    try:
        img = Image.open(io.BytesIO(head))
        width, height = img.size
        # Never getexif() on a PNG: it loads the pixels, which a header read does not have. EXIF that
        # precedes the pixels (JPEG APP1, PNG eXIf before IDAT, WebP) is in `info`; TIFF keeps it in tags.
        if img.info.get("exif"):
            exif = Image.Exif()
            exif.load(img.info["exif"])
            orientation = exif.get(0x0112)
        else:
            orientation = img.getexif().get(0x0112) if img.format == "TIFF" else None
    except Exception:  # noqa: BLE001 - any header Pillow cannot parse is "unknown", never a crash
        return None
    return (height, width) if orientation in ROTATED else (width, height)


class SizeReader:
    """Fills in sizes for many frame batches with one filesystem and one thread pool (a context manager).

    `root` is where the image paths are relative to. Local paths that leave it (through '..' or a symlink)
    are not read unless `allow_outside_root`, the same rule the workers apply before decoding. The
    filesystem is opened on first use, so a plan that commits nothing opens nothing.
    """

    def __init__(self, root: str, allow_outside_root: bool = False) -> None:
        self.root = root
        self.check = "://" not in root and not allow_outside_root
        self._data: DataRoot | None = None
        self._pool = ThreadPoolExecutor(THREADS)

    def __enter__(self) -> SizeReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self._pool.shutdown()

    def fill(self, frames: list[dict[str, Any]]) -> None:
        """Set width and height in place on frames of whole files that lack them."""
        todo = [f for f in frames if f.get("width") is None and f.get("byte_offset") is None]
        if todo:
            self._data = self._data or DataRoot.open(self.root)
            list(self._pool.map(self._one, todo))

    def _one(self, frame: dict[str, Any]) -> None:
        if self.check:
            try:
                resolve_inside(self.root, frame["image_path"], "image_path")
            except UnsafePath:
                return  # its decode is refused later, as a per-record unsafe_path error
        assert self._data is not None
        for length in HEADER_READS:
            try:
                head = self._data.read_bytes(frame["image_path"], 0, length)
            except OSError:
                return
            size = header_size(head)
            if size is not None:
                frame["width"], frame["height"] = size
                return
            if len(head) < length:  # the whole file was read: no larger read can help
                return


def fill_sizes(root: str, frames: list[dict[str, Any]], allow_outside_root: bool = False) -> None:
    """Set width and height in place on frames of whole files that lack them (one batch; see SizeReader)."""
    with SizeReader(root, allow_outside_root) as reader:
        reader.fill(frames)


__all__ = ["SizeReader", "fill_sizes", "header_size"]
