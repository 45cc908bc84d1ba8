"""Ground-truth instances of the datasets that carry them: what `oval score --truth` scores ADD against.

The paper scores ADD "based on whether the predicted anchor lies inside the ground-truth object (R_pos),
and whether both anchor and label match (R_obj)", so each reader yields, per OVAL image id, the image's
instances as full-resolution boolean masks with the category name R_obj compares labels with:

- `coco`: COCO-style instances JSON (COCO 2017's `annotations/instances_<split>.json`, or any file given
  with `--annotations`, e.g. LVIS v1): polygons and RLE decoded by pycocotools. Crowd regions
  (`iscrowd: 1`) are no instance to find, as in COCO's own evaluation. LVIS categories bring their
  `synonyms`, which only the synonym-aware column uses.
- `nuimages`: `<version>/object_ann.json` masks (base64 COCO RLE) with `category.json` names; a name is
  its last dotted part ('vehicle.car' -> 'car').
- `demo`: the generated `ground_truth.parquet`; a name is colour + category ('red chair'), as the demo's
  labels are.

Masks are decoded per image, when that image is scored. Every other dataset has no instance ground truth
that OVAL reads, and `open_truth` says so.
"""

from __future__ import annotations

import base64
import json
import os
import re
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np

from oval.datasets.base import DatasetError
from oval.datasets.storage import DataRoot
from oval.ids import image_id

ARTICLES = ("a ", "an ", "the ")


def normalize_name(name: str) -> str:
    """The comparison form of a label or category: lower case, underscores as spaces, whitespace collapsed,
    a parenthesised qualifier dropped ('bow_(weapon)' -> 'bow'), one leading article dropped, and a plural
    's' on the last word dropped ('chairs' -> 'chair'; not 'glass', not words of three letters or fewer)."""
    text = re.sub(r"\([^)]*\)", " ", name.lower().replace("_", " "))
    text = " ".join(text.split())
    for article in ARTICLES:
        if text.startswith(article):
            text = text[len(article) :]
            break
    words = text.split(" ")
    last = words[-1]
    if len(last) > 3 and last.endswith("s") and not last.endswith("ss"):
        words[-1] = last[:-1]
    return " ".join(words)


@dataclass(frozen=True)
class Instance:
    """One ground-truth object of an image."""

    category: str
    synonyms: tuple[str, ...]
    mask: np.ndarray  # bool, the image's height x width


class GroundTruth:
    """Instances by OVAL image id; each image's masks are decoded when first asked for."""

    def __init__(self, name: str, source: str, decoders: dict[str, Callable[[], list[Instance]]]) -> None:
        self.name, self.source, self._decoders = name, source, decoders
        self.has_synonyms = False

    def __contains__(self, image_id_: str) -> bool:
        return image_id_ in self._decoders

    def __len__(self) -> int:
        return len(self._decoders)

    def instances(self, image_id_: str) -> list[Instance]:
        return self._decoders[image_id_]()


def _load_json(data: DataRoot, rel: str) -> Any:
    try:
        return json.loads(data.read_bytes(rel))
    except FileNotFoundError as exc:
        raise DatasetError(f"{data.uri}/{rel}: not found") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{data.uri}/{rel}: not valid JSON ({exc})") from exc


def _coco_mask(segmentation: Any, height: int, width: int) -> np.ndarray:
    from pycocotools import mask as mask_utils

    if isinstance(segmentation, list):  # polygons: one RLE per part, merged
        rle = mask_utils.merge(mask_utils.frPyObjects(segmentation, height, width))
    elif isinstance(segmentation.get("counts"), list):  # uncompressed RLE
        rle = mask_utils.frPyObjects(segmentation, height, width)
    else:
        rle = segmentation
    return mask_utils.decode(rle).astype(bool)


def _coco_split(im: dict[str, Any], default: str | None, where: str) -> str:
    url = im.get("coco_url") or im.get("flickr_url") or ""
    match = re.search(r"/((?:train|val|test|unlabeled)\d{4})/[^/]+$", url)
    if match:
        return match.group(1)
    if default:
        return default
    raise DatasetError(
        f"{where}: image {im.get('id')} names no split folder (no coco_url and no split in the file name)"
    )


def _coco_instances(
    anns: list[dict[str, Any]], height: int, width: int, categories: dict[Any, tuple[str, tuple[str, ...]]], where: str
) -> list[Instance]:
    out = []
    for ann in anns:
        if ann["category_id"] not in categories:
            raise DatasetError(f"{where}: annotation {ann.get('id')} has unknown category {ann['category_id']}")
        name, synonyms = categories[ann["category_id"]]
        out.append(Instance(name, synonyms, _coco_mask(ann["segmentation"], height, width)))
    return out


def coco_truth(root: str, annotations: list[str] | None = None) -> GroundTruth:
    """COCO-style instances JSON; by default every `annotations/instances_<split>.json` under `root`."""
    data = DataRoot.open(root)
    files = annotations or [
        f"annotations/instances_{s}.json"
        for s in ("train2017", "val2017")
        if data.is_file(f"annotations/instances_{s}.json")
    ]
    if not files:
        raise DatasetError(
            f"dataset 'coco': no annotations/instances_<split>.json under {root}; pass --annotations FILE "
            "for another COCO-style instances file (e.g. LVIS)"
        )
    decoders: dict[str, Callable[[], list[Instance]]] = {}
    has_synonyms = False
    for file in files:
        is_external = os.path.isabs(file) or "://" in file
        source, rel = (DataRoot.open(os.path.dirname(file)), os.path.basename(file)) if is_external else (data, file)
        where = f"{source.uri}/{rel}"
        doc = _load_json(source, rel)
        if not isinstance(doc, dict) or not {"images", "annotations", "categories"} <= set(doc):
            raise DatasetError(f"{where}: not a COCO instances file (needs images, annotations and categories)")
        split_match = re.search(r"(train|val|test)(\d{4})", os.path.basename(file))
        default_split = split_match.group(0) if split_match else None
        categories = {
            c["id"]: (str(c["name"]), tuple(str(s) for s in c.get("synonyms") or ())) for c in doc["categories"]
        }
        has_synonyms |= any(syn for _, syn in categories.values())
        by_image: dict[Any, list[dict[str, Any]]] = defaultdict(list)
        for ann in doc["annotations"]:
            if not ann.get("iscrowd"):
                by_image[ann["image_id"]].append(ann)
        for im in doc["images"]:
            split = _coco_split(im, default_split, where)
            name = im.get("file_name") or os.path.basename(str(im.get("coco_url", "")))
            if not name:
                raise DatasetError(f"{where}: image {im.get('id')} has neither file_name nor coco_url")
            height, width = int(im["height"]), int(im["width"])

            decode = partial(_coco_instances, by_image.get(im["id"], []), height, width, categories, where)
            decoders[image_id("coco", f"{split}/{os.path.basename(name)}")] = decode
    truth = GroundTruth("coco", ", ".join(files), decoders)
    truth.has_synonyms = has_synonyms
    return truth


def _nuimages_instances(anns: list[dict[str, Any]], categories: dict[str, str], where: str) -> list[Instance]:
    from pycocotools import mask as mask_utils

    out = []
    for ann in anns:
        mask = ann.get("mask")
        if not mask or not mask.get("counts"):
            continue  # nuImages leaves some objects without a mask: nothing to contain an anchor
        name = categories.get(ann["category_token"])
        if name is None:
            raise DatasetError(f"{where}: {ann.get('token')} has an unknown category token")
        rle = {"size": mask["size"], "counts": base64.b64decode(mask["counts"])}
        out.append(Instance(name, (), mask_utils.decode(rle).astype(bool)))
    return out


def nuimages_truth(root: str) -> GroundTruth:
    """nuImages object annotations of every `<version>/` under `root` that has `object_ann.json`."""
    data = DataRoot.open(root)
    versions = [d for d in data.list_dirs() if data.is_file(f"{d}/object_ann.json")]
    if not versions:
        raise DatasetError(f"dataset 'nuimages': no <version>/object_ann.json under {root}")
    decoders: dict[str, Callable[[], list[Instance]]] = {}
    for version in versions:
        where = f"{data.uri}/{version}/object_ann.json"
        categories = {c["token"]: str(c["name"]).split(".")[-1] for c in _load_json(data, f"{version}/category.json")}
        files = {sd["token"]: sd for sd in _load_json(data, f"{version}/sample_data.json")}
        by_file: dict[str, list[dict[str, Any]]] = defaultdict(list)
        for ann in _load_json(data, f"{version}/object_ann.json"):
            sd = files.get(ann.get("sample_data_token"))
            if sd is None:
                raise DatasetError(f"{where}: {ann.get('token')} names an unknown sample_data token")
            by_file[sd["filename"]].append(ann)

        for filename, anns in by_file.items():
            decoders[image_id("nuimages", filename)] = partial(_nuimages_instances, anns, categories, where)
        for sd in files.values():  # a camera frame with no object is an image with no instance, not unknown
            decoders.setdefault(image_id("nuimages", sd["filename"]), list)
    return GroundTruth("nuimages", f"{root}/<version>/object_ann.json", decoders)


def _demo_instances(rows: list[dict[str, Any]]) -> list[Instance]:
    from oval.catalog import ALL_CATEGORIES
    from oval.datasets.demo.generate import HEIGHT, WIDTH
    from oval.masks import decode_rle

    out = []
    for row in rows:
        cat = ALL_CATEGORIES.get(row["category"])
        synonyms = tuple(f"{row['colour']} {s}" for s in (cat.synonyms if cat else ()))
        out.append(
            Instance(f"{row['colour']} {row['category']}", synonyms, decode_rle(row["mask_rle"], HEIGHT, WIDTH))
        )
    return out


def demo_truth(root: str) -> GroundTruth:
    import pyarrow.parquet as pq

    path = os.path.join(root, "ground_truth.parquet")
    if not os.path.exists(path):
        raise DatasetError(f"{path}: not found; is {root} a demo dataset root?")
    by_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in pq.read_table(path).to_pylist():
        by_image[row["image_path"]].append(row)

    decoders = {image_id("demo", rel): partial(_demo_instances, rows) for rel, rows in by_image.items()}
    truth = GroundTruth("demo", path, decoders)
    truth.has_synonyms = True
    return truth


TRUTH: dict[str, Callable[..., GroundTruth]] = {"coco": coco_truth, "nuimages": nuimages_truth, "demo": demo_truth}


def open_truth(dataset: str, root: str, annotations: list[str] | None = None) -> GroundTruth:
    if dataset not in TRUTH:
        raise DatasetError(
            f"dataset {dataset!r} has no instance ground truth that OVAL reads; datasets with it: {', '.join(TRUTH)}"
        )
    if annotations and dataset != "coco":
        raise DatasetError(f"--annotations is for COCO-style instances files; dataset {dataset!r} has its own tables")
    truth = coco_truth(root, annotations) if dataset == "coco" else TRUTH[dataset](root)
    if not len(truth):
        raise DatasetError(f"{truth.source}: no images")
    return truth


__all__ = ["GroundTruth", "Instance", "TRUTH", "normalize_name", "open_truth"]
