"""ScanNet: the raw release (`scans/<scene>/<scene>.sens`, read in place) or the exported frame folders.

The SensorData (.sens) format, little-endian: uint32 version (4); uint64 name length + name; four float32
4x4 matrices (colour intrinsics, colour extrinsics, depth intrinsics, depth extrinsics); int32 colour and
depth compression types; uint32 colour width, height, depth width, height; float32 depth shift; uint64
frame count; then per frame a float32 4x4 camera-to-world pose, uint64 colour and depth timestamps, uint64
colour and depth byte sizes, and the compressed colour image and depth image. OVAL reads only the frame
headers (seeking past the pixels) and records where each colour JPEG sits, so a worker decodes a frame
straight out of the .sens file; nothing is exported first.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from typing import Any

from oval.datasets.base import DatasetError, frame, is_image, require_root, trailing_int
from oval.datasets.storage import DataRoot

COLOR_COMPRESSION = {-1: "unknown", 0: "raw", 1: "png", 2: "jpeg"}
_FRAME_HEADER = struct.Struct("<16f4Q")  # pose, colour/depth timestamps, colour/depth sizes
SPLIT_DIRS = {"scans": "trainval", "scans_test": "test"}


def _matrix3(m4: list[float]) -> list[float]:
    return [m4[0], m4[1], m4[2], m4[4], m4[5], m4[6], m4[8], m4[9], m4[10]]


def read_sens_index(data: DataRoot, rel: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header of a .sens file and, per frame, its pose and where its colour image lies."""
    with data.fs.open_input_file(data._path(rel)) as f:

        def take(n: int) -> bytes:
            chunk = f.read(n)
            if len(chunk) != n:
                raise DatasetError(f"{data.uri}/{rel}: truncated .sens file (header ends early)")
            return chunk

        (version,) = struct.unpack("<I", take(4))
        if version != 4:
            raise DatasetError(f"{data.uri}/{rel}: .sens version {version}, expected 4")
        (name_len,) = struct.unpack("<Q", take(8))
        if name_len > 4096:
            raise DatasetError(f"{data.uri}/{rel}: not a .sens file (sensor name of {name_len} bytes)")
        sensor = take(name_len).decode("utf-8", "replace")
        mats = struct.unpack("<64f", take(256))
        color_type, depth_type = struct.unpack("<ii", take(8))
        cw, ch, dw, dh = struct.unpack("<4I", take(16))
        (depth_shift,) = struct.unpack("<f", take(4))
        (count,) = struct.unpack("<Q", take(8))
        header = {
            "sensor": sensor,
            "intrinsic_color": list(mats[0:16]),
            "color_compression": COLOR_COMPRESSION.get(color_type, str(color_type)),
            "depth_compression_type": depth_type,
            "color_width": cw,
            "color_height": ch,
            "depth_width": dw,
            "depth_height": dh,
            "depth_shift": depth_shift,
            "frames": count,
        }
        frames = []
        for i in range(count):
            values = _FRAME_HEADER.unpack(take(_FRAME_HEADER.size))
            color_size, depth_size = values[18], values[19]
            offset = f.tell()
            frames.append({"index": i, "pose": list(values[:16]), "offset": offset, "length": color_size})
            f.seek(offset + color_size + depth_size)
        if f.tell() > data.size(rel):
            raise DatasetError(f"{data.uri}/{rel}: truncated .sens file ({count} frames declared)")
    return header, frames


def _read_matrix(data: DataRoot, rel: str) -> list[float] | None:
    if not data.is_file(rel):
        return None
    try:
        values = [float(v) for v in data.read_bytes(rel).decode().split()]
    except (UnicodeDecodeError, ValueError) as exc:
        raise DatasetError(f"{data.uri}/{rel}: not a 4x4 matrix ({exc})") from exc
    if len(values) != 16:
        raise DatasetError(f"{data.uri}/{rel}: {len(values)} numbers, expected a 4x4 matrix")
    return values


class ScanNetReader:
    name = "scannet"
    layout = (
        "raw: ROOT/scans[_test]/<scene>/<scene>.sens (read in place); or exported: "
        "ROOT/[scans/]<scene>/color/<n>.jpg with pose/<n>.txt and intrinsic/intrinsic_color.txt"
    )
    root_env = "OVAL_SCANNET_ROOT"

    def frames(self, root: str) -> Iterator[dict]:
        require_root(self.name, root, self.root_env)
        data = DataRoot.open(root)
        sens = [r for r in data.list_files() if r.endswith(".sens")]
        if sens:
            yield from self._raw(data, sens)
            return
        yield from self._exported(data)

    def _raw(self, data: DataRoot, files: list[str]) -> Iterator[dict]:
        for rel in files:
            parts = rel.split("/")
            scene = parts[-2] if len(parts) >= 2 else parts[-1].removesuffix(".sens")
            split = SPLIT_DIRS.get(parts[0]) if len(parts) >= 3 else None
            header, frames = read_sens_index(data, rel)
            if header["color_compression"] not in ("jpeg", "png"):
                raise DatasetError(
                    f"{data.uri}/{rel}: colour compression {header['color_compression']!r} is not supported"
                )
            intrinsics = _matrix3(header["intrinsic_color"])
            for f in frames:
                bad_pose = any(v != v or abs(v) == float("inf") for v in f["pose"])  # untracked frames: -inf
                yield frame(
                    self.name,
                    rel,
                    key=f"{rel}#{f['index']}",
                    split=split,
                    scene=scene,
                    frame_index=f["index"],
                    width=header["color_width"],
                    height=header["color_height"],
                    pose=None if bad_pose else f["pose"],
                    intrinsics=intrinsics,
                    byte_offset=f["offset"],
                    byte_length=f["length"],
                )

    def _exported(self, data: DataRoot) -> Iterator[dict]:
        found = False
        for rel in data.list_files():
            parts = rel.split("/")
            if len(parts) < 3 or parts[-2] != "color" or not is_image(rel):
                continue
            found = True
            scene_dir = "/".join(parts[:-2])
            scene = parts[-3]
            index = trailing_int(parts[-1])
            k = intrinsic = None
            if index is not None:
                pose = _read_matrix(data, f"{scene_dir}/pose/{index}.txt")
                k = _read_matrix(data, f"{scene_dir}/intrinsic/intrinsic_color.txt")
                intrinsic = _matrix3(k) if k else None
            else:
                pose = None
            if pose is not None and any(v != v or abs(v) == float("inf") for v in pose):
                pose = None  # ScanNet marks frames without tracking with -inf poses
            split = SPLIT_DIRS.get(parts[0]) if len(parts) >= 4 else None
            yield frame(self.name, rel, split=split, scene=scene, frame_index=index, pose=pose, intrinsics=intrinsic)
        if not found:
            raise DatasetError(f"dataset 'scannet': no .sens files and no <scene>/color/*.jpg under {data.uri}")


__all__ = ["ScanNetReader", "read_sens_index"]
