"""Rendered-frame and frame-folder datasets: HM3D, Matterport3D, NaVILA, SUN RGB-D, ODIN, GrandTour.

They ship (or are rendered into) folders of frames per scene. The scene of a frame is the folder that holds
it, or the one above when that folder is named for the modality (rgb, color, image, ...); an optional
first level train/val/test/minival is the split; the frame index is the number the file name ends with.
Depth, semantic and normal renders are skipped.
"""

from __future__ import annotations

from collections.abc import Iterator

from oval.datasets.base import DatasetError, frame, is_image, require_root, trailing_int
from oval.datasets.storage import DataRoot

MODALITY_DIRS = {"rgb", "color", "colour", "image", "images", "img", "frames", "undistorted_color_images"}
SKIP_DIRS = {"depth", "semantic", "semantics", "normal", "normals", "mask", "masks", "instance", "seg"}
SPLITS = {"train", "val", "test", "minival", "training", "validation"}


class RenderedReader:
    name = "rendered"
    layout = "ROOT/[split/]<scene>/[rgb|color|image/]<frame>.{jpg,png}"
    root_env = "OVAL_RENDERED_ROOT"

    def __init__(self, dataset: str | None = None) -> None:
        self.dataset = dataset or self.name

    def frames(self, root: str) -> Iterator[dict]:
        require_root(self.dataset, root, self.root_env)
        data = DataRoot.open(root)
        found = False
        for rel in data.list_files():
            parts = rel.split("/")
            if not is_image(rel) or any(p.lower() in SKIP_DIRS for p in parts[:-1]) or parts[-1].startswith("."):
                continue
            split = parts[0] if len(parts) > 2 and parts[0].lower() in SPLITS else None
            dirs = parts[1:-1] if split else parts[:-1]
            if dirs and dirs[-1].lower() in MODALITY_DIRS:
                dirs = dirs[:-1]
            scene = dirs[-1] if dirs else None
            found = True
            yield frame(self.dataset, rel, split=split, scene=scene, frame_index=trailing_int(parts[-1]))
        if not found:
            raise DatasetError(f"dataset {self.dataset!r}: no frames under {root} (layout: {self.layout})")


def rendered(name: str, env: str, description: str) -> type[RenderedReader]:
    """A rendered-frame reader class for one dataset (its name, root variable and layout note)."""
    return type(
        f"{name.title().replace('-', '')}Reader",
        (RenderedReader,),
        {
            "name": name,
            "root_env": env,
            "layout": f"{RenderedReader.layout} ({description})",
            "__init__": lambda self: RenderedReader.__init__(self, name),
        },
    )


HM3D = rendered("hm3d", "OVAL_HM3D_ROOT", "scenes named NNNNN-<id>; val 00800-00899 and test 00900-00999 excluded")
MATTERPORT3D = rendered(
    "matterport3d", "OVAL_MATTERPORT3D_ROOT", "scenes named by house id; the 11 val and 18 test houses excluded"
)
NAVILA = rendered("navila", "OVAL_NAVILA_ROOT", "one folder per trajectory")
SUNRGBD = rendered("sunrgbd", "OVAL_SUNRGBD_ROOT", "e.g. SUNRGBD/kv1/NYUdata/NYU0001/image/NYU0001.jpg")
ODIN = rendered("odin", "OVAL_ODIN_ROOT", "one folder per scene")
GRANDTOUR = rendered("grandtour", "OVAL_GRANDTOUR_ROOT", "one folder per mission and camera")
