"""`oval export coco`: a run's objects as COCO instances JSON with one keypoint per object.

COCO has no field for a noun phrase per object, so each distinct label is a category (`supercategory`
"oval"), with one keypoint named "anchor" (visibility 2). `bbox` is the mask's bounding box from the
annotations table (0-1000 edges mapped to pixels, so within a pixel of the mask's), and `area` the mask's
area. With masks, `segmentation` is the mask itself as COCO RLE, read from the run's `proposals` table
(the only place a run keeps masks), and `bbox` / `area` are exact. OVAL's own fields (object id,
description, verdict, reason, proposer, score, run) are kept under `oval` in each annotation, and each
image names its OVAL image id; COCO readers ignore keys they do not know.

A run at the paper's scale exports millions of objects, so the document is streamed to its file, never
held: the bytes are those `json.dumps` gives the whole document.
"""

from __future__ import annotations

import json
import os
import posixpath
from collections.abc import Iterator
from dataclasses import dataclass
from typing import IO, Any

import duckdb

from oval.interchange.objects import COLUMNS, RunSource, pixel, run_sources
from oval.mixtures.paths import relative_image
from oval.reports.db import report_connection
from oval.reports.runs import ReportError, table_files

BATCH = 50_000  # rows fetched from DuckDB at a time: the document is streamed, never held


@dataclass
class CocoExport:
    """What an export wrote."""

    path: str
    annotations: int
    images: int
    categories: int
    image_root: str


def _query(
    con: duckdb.DuckDBPyConnection, source: RunSource, verdicts: tuple[str, ...] | None, select: str, tail: str,
    masks: bool = False,
) -> Any:  # fmt: skip
    where, params = source.where(verdicts)
    table = "read_parquet(?, union_by_name = true)"
    joined = ""
    if masks:
        proposals = table_files(source.run, "proposals")
        if not proposals:
            raise ReportError(f"{source.run}: no complete proposals shards, so no masks to export")
        joined = " LEFT JOIN (SELECT object_id, mask_rle FROM read_parquet(?)) m USING (object_id)"
        params = [proposals, *params]
    return con.execute(f"SELECT {select} FROM {table} a{joined}{where} {tail}", [source.files, *params])


def _rows(cursor: Any) -> Iterator[dict[str, Any]]:
    names = [d[0] for d in cursor.description]
    while batch := cursor.fetchmany(BATCH):
        for values in batch:
            yield dict(zip(names, values, strict=True))


def _items(f: IO[bytes], items: Iterator[dict[str, Any]]) -> int:
    """Write `items` as the elements of a JSON list, as json.dumps separates them; returns how many."""
    n, chunk = 0, []
    for item in items:
        chunk.append(("" if n == 0 else ", ") + json.dumps(item))
        n += 1
        if len(chunk) >= BATCH:
            f.write("".join(chunk).encode())
            chunk = []
    f.write("".join(chunk).encode())
    return n


def _annotations(
    cons: dict[str, duckdb.DuckDBPyConnection], sources: list[RunSource], verdicts: tuple[str, ...] | None,
    masks: bool, image_ids: dict[str, int], category: dict[str, int],
) -> Iterator[dict[str, Any]]:  # fmt: skip
    from pycocotools import mask as mask_utils

    columns = ", ".join(f"a.{c}" for c in COLUMNS) + (", m.mask_rle" if masks else "")
    number = 0
    for source in sources:
        cursor = _query(
            cons[source.run],
            source,
            verdicts,
            columns,
            "ORDER BY a.image_path, a.image_id, a.proposer, a.object_id",
            masks,
        )
        for o in _rows(cursor):
            w, h = o["width"], o["height"]
            x0, y0 = pixel(o["box_x0"], w), pixel(o["box_y0"], h)
            bbox = [x0, y0, round(pixel(o["box_x1"], w) - x0, 2), round(pixel(o["box_y1"], h) - y0, 2)]
            number += 1
            ann: dict[str, Any] = {
                "id": number,
                "image_id": image_ids[o["image_id"]],
                "category_id": category[o["label"]],
                "bbox": bbox,
                "area": round(o["area_fraction"] * w * h, 2),
                "iscrowd": 0,
                "keypoints": [pixel(o["anchor_x"], w), pixel(o["anchor_y"], h), 2],
                "num_keypoints": 1,
                "score": o["score"],
            }
            if masks:
                if o["mask_rle"] is None:
                    raise ReportError(f"{source.run}: object {o['object_id']} has no mask in its proposals")
                rle = {"size": [h, w], "counts": o["mask_rle"]}
                ann["segmentation"] = rle
                ann["bbox"] = [float(v) for v in mask_utils.toBbox({**rle, "counts": rle["counts"].encode()})]
                ann["area"] = float(mask_utils.area({**rle, "counts": rle["counts"].encode()}))
            o["run"], o["anchor_method"] = source.run, source.anchor_method
            ann["oval"] = {
                k: o[k] for k in ("object_id", "description", "verdict", "reason", "proposer", "run", "anchor_method")
            }
            yield ann


def write_coco(
    run_dirs: list[str], out: str, verdicts: tuple[str, ...] | None = None, masks: bool = False,
    partial: str | None = None,
) -> CocoExport:  # fmt: skip
    """The runs' objects (only `verdicts` when given) as one COCO document at `out` (a local path or an s3://
    URI), written atomically. It is streamed: DuckDB reads the runs twice (the images and labels, then the
    objects in order), and only the images' ids and the labels are held, never the objects."""
    from oval.rundir import RunStore

    image_root, sources = run_sources(run_dirs, "a COCO reader")
    cons = {source.run: report_connection(source.run) for source in sources}  # one per run, for its three reads
    labels: set[str] = set()
    with_objects = set()
    for source in sources:
        found = {label for (label,) in _query(cons[source.run], source, verdicts, "DISTINCT label", "").fetchall()}
        labels |= found
        if found:
            with_objects.add(source.run)
    category = {label: k for k, label in enumerate(sorted(labels), start=1)}
    info: dict[str, Any] = {
        "description": "OVAL pseudo-labels",
        "image_root": image_root,
        "runs": sorted(with_objects),
    }
    if partial:
        info["partial"] = partial
    image_ids: dict[str, int] = {}

    def images() -> Iterator[dict[str, Any]]:
        # Numbered as they first appear among the objects: run by run, each run's in image_path order.
        for source in sources:
            select = "image_id, any_value(image_path) AS p, any_value(width), any_value(height), any_value(dataset)"
            cursor = _query(cons[source.run], source, verdicts, select, "GROUP BY image_id ORDER BY p, image_id")
            while batch := cursor.fetchmany(BATCH):
                for image_id, path, width, height, dataset in batch:
                    if image_id in image_ids:
                        continue
                    image_ids[image_id] = len(image_ids) + 1
                    yield {
                        "id": image_ids[image_id],
                        "file_name": relative_image(source.prefix, path),
                        "width": width,
                        "height": height,
                        "oval_image_id": image_id,
                        "dataset": dataset,
                    }

    folder, name = posixpath.split(out) if "://" in out else os.path.split(out)
    with RunStore.open(folder or ".").atomic_writer(name) as f:
        f.write(f'{{"info": {json.dumps(info)}, "images": ['.encode())
        n_images = _items(f, images())
        f.write(b'], "annotations": [')
        n_annotations = _items(f, _annotations(cons, sources, verdicts, masks, image_ids, category))
        categories = [
            {"id": k, "name": label, "supercategory": "oval", "keypoints": ["anchor"], "skeleton": []}
            for label, k in category.items()
        ]
        f.write(f'], "categories": {json.dumps(categories)}}}'.encode())
    path = f"{folder.rstrip('/')}/{name}" if "://" in out else os.path.join(folder or ".", name)
    return CocoExport(path, n_annotations, n_images, len(categories), image_root)


def write_fiftyone_dir(
    run_dirs: list[str], out: str, verdicts: tuple[str, ...] | None = None, partial: str | None = None
) -> CocoExport:
    """FiftyOne's COCODetectionDataset layout in the local folder `out`: `labels.json` and `data`, a symbolic
    link to the images' root (the export's `file_name`s are relative to it); the masks included."""
    image_root, _ = run_sources(run_dirs, "FiftyOne")
    if "://" in out or "://" in image_root:
        where = out if "://" in out else image_root
        raise ValueError(
            f"{where}: FiftyOne reads a dataset folder and its images from local disk; export with `oval export "
            "coco` and pass the images' location as data_path to fo.Dataset.from_dir"
        )
    os.makedirs(out, exist_ok=True)
    data = os.path.join(out, "data")
    target = os.path.abspath(image_root)
    if os.path.islink(data) and os.readlink(data) != target:
        os.remove(data)  # a re-export of other runs: the link follows the new root
    if not os.path.lexists(data):
        os.symlink(target, data, target_is_directory=True)
    elif not os.path.islink(data):
        raise ValueError(f"{data}: exists and is not OVAL's link to the images; choose another --out")
    return write_coco(run_dirs, os.path.join(out, "labels.json"), verdicts, masks=True, partial=partial)


__all__ = ["CocoExport", "write_coco", "write_fiftyone_dir"]
