"""Golden sets: sample whole images from runs for humans to judge, read their verdicts back, validated.

A golden folder holds `golden.csv` (one row per object, `GoldenRow`), `images/<image_id>.png` (the upright
image the run labeled, lossless so a judge re-run sees the same pixels) and `overlays/<image_id>.jpg` (the
image with each object's anchor drawn and numbered, the number being the row's `marker`). A person opens
an overlay, and for each marker writes true or false into `human_correct`.
"""

from __future__ import annotations

import csv
import os
from collections import defaultdict
from typing import Any

import cv2
import numpy as np
import pyarrow.parquet as pq
from pydantic import ValidationError

from oval.ids import stable_hash
from oval.imaging import ImageDecodeError, read_image
from oval.paths import InsideRoot, UnsafePath
from oval.reports.db import report_connection
from oval.reports.runs import ReportError, anchor_method, run_meta, table_files
from oval.reports.sample import frame_locations, ranked, rows_of, values_of
from oval.schemas import GoldenRow

GOLDEN_CSV = "golden.csv"
GOLDEN_PARQUET = "golden.parquet"
COLUMNS = list(GoldenRow.model_fields)
_OPTIONAL = {name for name, f in GoldenRow.model_fields.items() if not f.is_required()}
MAX_ROW_ERRORS = 20


class GoldenError(ReportError):
    """A golden table that cannot be used; the message lists each bad row."""


def pixel_of(coord: int, size: int) -> int:
    """The pixel a 0-1000 coordinate falls on (the inverse of the anchor stage's normalisation)."""
    return int(min(size - 1, max(0, round(coord * size / 1000.0 - 0.5))))


def _read_rows(folder: str) -> tuple[str, list[dict[str, Any]]]:
    parquet, text = os.path.join(folder, GOLDEN_PARQUET), os.path.join(folder, GOLDEN_CSV)
    if os.path.exists(parquet):
        with pq.ParquetFile(parquet) as f:  # not read_table: its dataset reader imports pandas (0.5 s)
            return parquet, f.read().to_pylist()
    if os.path.exists(text):
        with open(text, newline="", encoding="utf-8") as f:
            rows = [{k: (None if v == "" and k in _OPTIONAL else v) for k, v in r.items()} for r in csv.DictReader(f)]
        return text, rows
    raise GoldenError(f"{folder}: no {GOLDEN_CSV} or {GOLDEN_PARQUET} (make one with `oval golden export`)")


def load_golden(folder: str) -> list[GoldenRow]:
    """The golden table of `folder`, every row validated; all bad rows are reported at once."""
    path, raw = _read_rows(folder)
    rows: list[GoldenRow] = []
    problems: list[str] = []
    seen: set[tuple[str, str | None]] = set()
    inside = InsideRoot(folder)
    for line, values in enumerate(raw, start=2 if path.endswith(".csv") else 1):  # CSV line 1 is the header
        where = f"row {line}" + (f" ({values.get('object_id')})" if values.get("object_id") else "")
        unknown = [k for k in values if k not in GoldenRow.model_fields and k is not None]
        try:
            row = GoldenRow.model_validate({k: v for k, v in values.items() if k in GoldenRow.model_fields})
            inside.resolve(row.image_path, "image_path")
        except ValidationError as exc:
            problems += [f"{where}: {'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()]
            continue
        except UnsafePath as exc:
            problems.append(f"{where}: {exc}")
            continue
        if unknown:
            problems.append(f"{where}: unknown column(s) {unknown}")
        # One object of an interior and of a centre run shares its id (same proposal): the anchor method
        # tells them apart, so one golden folder holds both.
        key = (row.object_id, row.anchor_method)
        if key in seen:
            of = f" (anchor_method {row.anchor_method})" if row.anchor_method else ""
            problems.append(f"{where}: object_id {row.object_id}{of} appears twice")
        seen.add(key)
        rows.append(row)
    if problems:
        shown = "\n  ".join(problems[:MAX_ROW_ERRORS])
        more = f"\n  ... and {len(problems) - MAX_ROW_ERRORS} more" if len(problems) > MAX_ROW_ERRORS else ""
        raise GoldenError(f"{path}: {len(problems)} problem(s):\n  {shown}{more}")
    if not rows:
        raise GoldenError(f"{path}: no rows")
    return rows


def write_golden(folder: str, rows: list[GoldenRow]) -> str:
    path = os.path.join(folder, GOLDEN_CSV)
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            values = row.model_dump()
            values["human_correct"] = "" if row.human_correct is None else str(row.human_correct).lower()
            writer.writerow({k: "" if v is None else v for k, v in values.items()})
    os.replace(tmp, path)
    from oval.reports.golden_page import write_golden_index

    write_golden_index(folder, rows)  # the page shows the table as it now is
    return path


def _allocate(counts: dict[str, int], total: int) -> dict[str, int]:
    """Images per stratum, proportional to its size (largest remainder), at least one each where possible."""
    strata = sorted(counts)
    total = min(total, sum(counts.values()))
    base = {s: min(counts[s], 1 if total >= len(strata) else 0) for s in strata}
    left = total - sum(base.values())
    weight = sum(counts.values())
    share = {s: left * counts[s] / weight for s in strata}
    alloc = {s: base[s] + min(counts[s] - base[s], int(share[s])) for s in strata}
    for s in sorted(strata, key=lambda s: (-(share[s] - int(share[s])), s)):
        if sum(alloc.values()) >= total:
            break
        if alloc[s] < counts[s]:
            alloc[s] += 1
    return alloc


def _draw_overlay(image: np.ndarray, points: list[tuple[int, int, int]]) -> np.ndarray:
    """Numbered markers at the anchors, in one neutral colour: the overlay must not hint at the judge's verdict.
    Numbers are white on a black outline (readable on light walls and dark floors) and always inside the
    picture; sizes follow the image width."""
    from oval.reports.view import number_position

    canvas = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    h, w = canvas.shape[:2]
    unit = max(1.0, w / 640)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.6 * unit
    for x, y, number in points:
        cv2.circle(canvas, (x, y), round(7 * unit), (0, 0, 0), -1)
        cv2.circle(canvas, (x, y), round(5 * unit), (0, 230, 255), -1)
        (tw, th), _ = cv2.getTextSize(str(number), font, scale, 2)
        nx, ny = number_position(x, y, w, h, size=max(tw / 2, th))
        org = (round(nx), round(ny))
        # The outline is the number drawn in black at small offsets: OpenCV 5 caps the stroke thickness, so a
        # thick black pass under the white one would not show.
        r = max(2, round(2 * unit))
        for dx in range(-r, r + 1):
            for dy in range(-r, r + 1):
                if dx * dx + dy * dy <= r * r:
                    cv2.putText(
                        canvas, str(number), (org[0] + dx, org[1] + dy), font, scale, (0, 0, 0), 2, cv2.LINE_AA
                    )
        cv2.putText(canvas, str(number), org, font, scale, (255, 255, 255), 2, cv2.LINE_AA)
    return canvas


def parse_per_dataset(text: str) -> dict[str, int]:
    """`coco=30,navila=30,nuscenes=25,grandtour=15` -> {dataset: images}."""
    counts: dict[str, int] = {}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, sep, value = part.partition("=")
        if not sep or not name.strip() or not value.strip().isdigit() or int(value) < 1:
            raise GoldenError(f"--per-dataset: {part!r} is not DATASET=IMAGES with IMAGES >= 1")
        if name.strip() in counts:
            raise GoldenError(f"--per-dataset: {name.strip()!r} given twice")
        counts[name.strip()] = int(value)
    if not counts:
        raise GoldenError("--per-dataset: no DATASET=IMAGES given")
    return counts


def export_golden(
    run_dirs: list[str], out: str, images: int = 100, seed: int = 0, per_dataset: dict[str, int] | None = None
) -> list[GoldenRow]:
    """Sample whole images from the runs, stratified by dataset, into a golden folder to judge.

    `per_dataset` fixes the images of each dataset (the paper's protocol: 30 COCO, 30 NaVILA, 25 nuScenes,
    15 GrandTour); otherwise `images` are spread over the datasets in proportion to their size."""
    if images < 1:
        raise GoldenError("--images must be at least 1")
    # Strata are datasets; a chosen image brings the objects of every run (every proposer) on it, so the
    # proposers are compared on the same images and `images` counts what a person has to look at. Only the
    # chosen images' rows are fetched: a run at the paper's scale has 10.7 M objects.
    sources = []
    for run_dir in run_dirs:
        files = table_files(run_dir, "annotations")
        root = run_meta(run_dir).get("config", {}).get("root")
        if not root:
            raise ReportError(f"{run_dir}/run.json: no dataset root recorded; cannot copy its images")
        sources.append((run_dir, root, report_connection(run_dir, root), files, table_files(run_dir, "frames")))
    # The strata's images (those of every run, each once) are counted and streamed to the ranking by DuckDB
    # over all the runs' annotations: kept as Python sets, 1.3 M image ids raised the peak by 260 MiB.
    every = report_connection(*run_dirs)
    annotations = [f for source in sources for f in source[3]]
    sizes = dict(
        every.execute(
            "SELECT dataset, count(DISTINCT image_id) FROM read_parquet(?, union_by_name = true) GROUP BY dataset",
            [annotations],
        ).fetchall()
    )
    if per_dataset is not None:
        unknown = sorted(set(per_dataset) - set(sizes))
        if unknown:
            raise GoldenError(
                f"--per-dataset: no images of {', '.join(map(repr, unknown))} in these runs "
                f"(they hold {', '.join(sorted(sizes)) or 'nothing'})"
            )
        short = [f"{d} has {sizes[d]} < {n}" for d, n in sorted(per_dataset.items()) if sizes[d] < n]
        if short:
            raise GoldenError(f"--per-dataset: not enough labeled images: {'; '.join(short)}")
        alloc = {s: per_dataset.get(s, 0) for s in sizes}
    else:
        alloc = _allocate(sizes, images)
    # An image id fixes its dataset, so the chosen ids alone select the rows. The seeded order is computed
    # once per chosen image and orders the golden rows across the strata.
    chosen = []
    for stratum in sorted(sizes):
        if alloc[stratum]:
            ids = every.sql(
                "SELECT DISTINCT image_id FROM read_parquet(?, union_by_name = true) WHERE dataset = ?",
                params=[annotations, stratum],
            ).to_arrow_reader()
            chosen += ranked(values_of(batch.column(0) for batch in ids), "golden", seed, alloc[stratum])
    rank = {i: stable_hash("golden", seed, i) for i in chosen}
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    os.makedirs(os.path.join(out, "overlays"), exist_ok=True)
    columns = [
        "object_id", "image_id", "image_path", "width", "height", "anchor_x", "anchor_y", "label",
        "description", "proposer", "dataset",
    ]  # fmt: skip
    picked = []
    for run_dir, root, con, files, frame_files in sources:
        method = anchor_method(run_dir)
        inside = frame_locations(con, frame_files, sorted(rank))  # frames inside .sens files
        for o in rows_of(con, files, columns, sorted(rank)):
            o["anchor_method"], o["root"], o["inside"] = method, root, inside.get(o["image_id"], (None, None))
            picked.append(o)
    picked.sort(key=lambda o: (rank[o["image_id"]], o["proposer"]))  # stable: the files' order kept within
    per_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for o in picked:
        per_image[o["image_id"]].append(o)
    rows: list[GoldenRow] = []
    for image_id, objs in per_image.items():
        first = objs[0]
        try:
            image = read_image(first["root"], first["image_path"], *first["inside"])
        except ImageDecodeError as exc:
            raise ReportError(f"{first['root']}: {exc}") from exc
        rel = f"images/{image_id}.png"
        cv2.imwrite(os.path.join(out, rel), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        points = []
        for number, o in enumerate(objs, start=1):
            x, y = pixel_of(o["anchor_x"], o["width"]), pixel_of(o["anchor_y"], o["height"])
            points.append((x, y, number))
            rows.append(
                GoldenRow(
                    **{k: o[k] for k in COLUMNS if k in o and k != "image_path"},
                    image_path=rel,
                    marker=number,
                    human_correct=None,
                )
            )
        cv2.imwrite(os.path.join(out, "overlays", f"{image_id}.jpg"), _draw_overlay(image, points))
    write_golden(out, rows)
    with open(os.path.join(out, "HOWTO.txt"), "w") as f:
        f.write(
            "For each row of golden.csv, open overlays/<image_id>.jpg and find the yellow marker numbered `marker`.\n"
            "Write true in human_correct only if all three are correct: the point is on one real object, `label`\n"
            "(the noun phrase) names that object, and `description` (the short description) fits it; else false.\n"
            "Leave it empty to skip the object. Then: oval report golden RUN --golden <this folder>\n"
        )
    return rows


def demo_golden(run_dirs: list[str], out: str, images: int = 100, seed: int = 0) -> list[GoldenRow]:
    """A golden set of demo images whose "human" verdicts come from the demo's ground truth."""
    from oval.datasets.demo.truth import DemoTruth

    roots = {run_meta(r).get("config", {}).get("root") for r in run_dirs}
    datasets = {run_meta(r).get("config", {}).get("dataset") for r in run_dirs}
    if datasets != {"demo"} or len(roots) != 1:
        raise GoldenError(
            f"golden demo needs runs of the demo dataset with one root, got {sorted(map(str, datasets))}"
        )
    truth = DemoTruth(roots.pop())  # checked before any image is copied
    rows = export_golden(run_dirs, out, images, seed)
    source_paths = _source_paths(run_dirs)
    judged = []
    for row in rows:
        px = (pixel_of(row.anchor_x, row.width), pixel_of(row.anchor_y, row.height))
        correct = truth.is_correct(source_paths[row.image_id], row.label, px, (row.width, row.height))
        judged.append(row.model_copy(update={"human_correct": correct}))
    write_golden(out, judged)
    return judged


def _source_paths(run_dirs: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for run_dir in run_dirs:
        con = report_connection(run_dir)
        files = table_files(run_dir, "frames")
        out.update(con.execute("SELECT image_id, image_path FROM read_parquet(?)", [files]).fetchall())
    return out


__all__ = [
    "parse_per_dataset",
    "GoldenError",
    "demo_golden",
    "export_golden",
    "load_golden",
    "pixel_of",
    "write_golden",
]
