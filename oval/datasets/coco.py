"""COCO 2017: train2017/, val2017/, test2017/, unlabeled2017/, with the instances / image-info JSON where present.

Frames come from the JSON's `images` (file name, width, height) when the annotation file is there, else
from the folder. Ground-truth instances stay in their JSON for evaluating pseudo-labels; no model sees them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

from oval.datasets.base import DatasetError, frame, is_image, require_root
from oval.datasets.storage import DataRoot

SPLITS = ("train2017", "val2017", "test2017", "unlabeled2017")
INDEX = {
    "train2017": "annotations/instances_train2017.json",
    "val2017": "annotations/instances_val2017.json",
    "test2017": "annotations/image_info_test2017.json",
    "unlabeled2017": "annotations/image_info_unlabeled2017.json",
}


class CocoReader:
    name = "coco"
    layout = "ROOT/{train,val,test,unlabeled}2017/*.jpg + ROOT/annotations/{instances,image_info}_<split>.json"
    root_env = "OVAL_COCO_ROOT"

    def frames(self, root: str) -> Iterator[dict]:
        require_root(self.name, root, self.root_env)
        data = DataRoot.open(root)
        splits = [s for s in SPLITS if data.is_dir(s)]
        if not splits:
            raise DatasetError(f"dataset 'coco': none of {', '.join(SPLITS)} under {root}")
        for split in splits:
            index = INDEX[split]
            if data.is_file(index):
                try:
                    images = json.loads(data.read_bytes(index))["images"]
                except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError) as exc:
                    raise DatasetError(f"{root}/{index}: unreadable COCO index ({exc})") from exc
                for im in sorted(images, key=lambda im: im["file_name"]):
                    name = str(im["file_name"])
                    if "/" in name or name.startswith("."):
                        raise DatasetError(f"{root}/{index}: file_name {name!r} must be a plain file name")
                    yield frame(
                        self.name, f"{split}/{name}", split=split, width=im.get("width"), height=im.get("height")
                    )
            else:
                for rel in data.list_files(split, recursive=False):
                    if is_image(rel):
                        yield frame(self.name, rel, split=split)
