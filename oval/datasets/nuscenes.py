"""nuScenes and nuImages: camera frames from the dataset's JSON tables.

`sample_data.json` gives each file (`filename`, `fileformat`, `is_key_frame`, `width`, `height`); its
`calibrated_sensor_token` leads to the camera intrinsics and, through `sensor.json`, to the channel and
modality. Only camera data is kept (all cameras), keyframes only unless OVAL_NUSCENES_ALL_FRAMES=1.
nuScenes frames get their scene (sample -> scene) and the camera-to-world pose (ego pose x sensor
extrinsics); nuImages frames get their log as the scene.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from typing import Any

import numpy as np

from oval.datasets.base import DatasetError, frame, require_root
from oval.datasets.storage import DataRoot

TABLES = ("sample_data", "calibrated_sensor", "sensor", "sample")
IMAGE_FORMATS = {"jpg", "jpeg", "png"}


def _rotation(q: list[float]) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _transform(translation: list[float], rotation: list[float]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = _rotation(rotation)
    m[:3, 3] = translation
    return m


class NuScenesReader:
    name = "nuscenes"
    layout = (
        "ROOT/<version>/{sample_data,calibrated_sensor,sensor,sample,scene,ego_pose}.json + ROOT/samples/CAM_*/..."
    )
    root_env = "OVAL_NUSCENES_ROOT"

    def _table(self, data: DataRoot, version: str, name: str, required: bool = True) -> list[dict[str, Any]]:
        rel = f"{version}/{name}.json"
        if not data.is_file(rel):
            if required:
                raise DatasetError(f"{data.uri}/{rel}: missing table")
            return []
        try:
            rows = json.loads(data.read_bytes(rel))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{data.uri}/{rel}: unreadable table ({exc})") from exc
        if not isinstance(rows, list):
            raise DatasetError(f"{data.uri}/{rel}: expected a JSON list of records")
        return rows

    def _scene_of(self, data: DataRoot, version: str) -> dict[str, str]:
        scenes = {s["token"]: s["name"] for s in self._table(data, version, "scene", required=False)}
        return {s["token"]: scenes.get(s.get("scene_token"), "") for s in self._table(data, version, "sample")}

    def _pose(self, data: DataRoot, version: str) -> dict[str, dict[str, Any]]:
        return {p["token"]: p for p in self._table(data, version, "ego_pose", required=False)}

    def frames(self, root: str) -> Iterator[dict]:
        require_root(self.name, root, self.root_env)
        data = DataRoot.open(root)
        versions = [d for d in data.list_dirs() if data.is_file(f"{d}/sample_data.json")]
        if not versions:
            raise DatasetError(f"dataset {self.name!r}: no <version>/sample_data.json under {root}")
        everything = os.environ.get("OVAL_NUSCENES_ALL_FRAMES") == "1"
        for version in versions:
            sensors = {s["token"]: s for s in self._table(data, version, "sensor")}
            calibrated = {c["token"]: c for c in self._table(data, version, "calibrated_sensor")}
            scene_of = self._scene_of(data, version)
            poses = self._pose(data, version)
            rows = self._table(data, version, "sample_data")
            for sd in sorted(rows, key=lambda r: r["filename"]):
                if str(sd.get("fileformat", "")).lower() not in IMAGE_FORMATS:
                    continue
                if not everything and not sd.get("is_key_frame", False):
                    continue
                cal = calibrated.get(sd.get("calibrated_sensor_token"))
                sensor = sensors.get(cal.get("sensor_token")) if cal else None
                if cal is None or sensor is None:
                    raise DatasetError(f"{root}/{version}/sample_data.json: {sd['token']} has no calibrated camera")
                if sensor.get("modality") != "camera":
                    continue
                k = cal.get("camera_intrinsic") or []
                pose = None
                ego = poses.get(sd.get("ego_pose_token"))
                if ego is not None:
                    world = _transform(ego["translation"], ego["rotation"]) @ _transform(
                        cal["translation"], cal["rotation"]
                    )
                    pose = [float(v) for v in world.reshape(-1)]
                yield frame(
                    self.name,
                    sd["filename"],
                    split=version,
                    scene=self.scene(sd, scene_of, data, version),
                    camera=sensor.get("channel"),
                    width=sd.get("width"),
                    height=sd.get("height"),
                    intrinsics=[float(v) for row in k for v in row] if k else None,
                    pose=pose,
                )

    def scene(self, sd: dict[str, Any], scene_of: dict[str, str], data: DataRoot, version: str) -> str | None:
        return scene_of.get(sd.get("sample_token")) or None


class NuImagesReader(NuScenesReader):
    name = "nuimages"
    layout = "ROOT/<version>/{sample_data,calibrated_sensor,sensor,sample,log}.json + ROOT/samples/CAM_*/..."
    root_env = "OVAL_NUIMAGES_ROOT"

    def _scene_of(self, data: DataRoot, version: str) -> dict[str, str]:
        logs = {lg["token"]: lg.get("logfile", "") for lg in self._table(data, version, "log", required=False)}
        return {s["token"]: logs.get(s.get("log_token"), "") for s in self._table(data, version, "sample")}
