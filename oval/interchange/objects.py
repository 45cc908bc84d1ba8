"""The objects of complete runs, with each image's path relative to one image root, for the exports."""

from __future__ import annotations

from dataclasses import dataclass

from oval.mixtures.paths import common_root, prefix_under
from oval.reports.runs import ReportError, anchor_method, refuse_container_frames, run_meta, table_files

COLUMNS = (
    "object_id",
    "image_id",
    "image_path",
    "dataset",
    "proposer",
    "width",
    "height",
    "anchor_x",
    "anchor_y",
    "box_x0",
    "box_y0",
    "box_x1",
    "box_y1",
    "area_fraction",
    "score",
    "label",
    "description",
    "verdict",
    "reason",
)


def dataset_root(run_dir: str) -> str:
    meta = run_meta(run_dir)
    if not meta:
        raise ReportError(f"{run_dir}: not an OVAL run directory (no run.json); `oval label` makes one")
    root = meta.get("config", {}).get("root")
    if not root:
        raise ReportError(f"{run_dir}/run.json: no dataset root recorded; cannot name its images")
    return str(root)


@dataclass
class RunSource:
    """One run as the exports read it: its annotation files, where its images lie under the common root."""

    run: str
    files: list[str]
    prefix: str
    anchor_method: str | None

    def where(self, verdicts: tuple[str, ...] | None) -> tuple[str, list[str]]:
        """The SQL filter on `verdicts` (all when None) and its parameters."""
        if not verdicts:
            return "", []
        return f" WHERE verdict IN ({', '.join('?' * len(verdicts))})", list(verdicts)


def run_sources(run_dirs: list[str], reader: str) -> tuple[str, list[RunSource]]:
    """The images' common root and each run's source, checked before anything is read: `reader` (a COCO
    reader, Label Studio) must be able to open each image by its path."""
    roots = {run: dataset_root(run) for run in run_dirs}
    image_root = common_root(list(roots.values()))
    sources = []
    for run in run_dirs:
        files = table_files(run, "annotations")
        if not files:
            raise ReportError(f"{run}: no complete annotation shards")
        refuse_container_frames(run, reader)
        sources.append(RunSource(run, files, prefix_under(roots[run], image_root), anchor_method(run)))
    return image_root, sources


def pixel(coord: int, size: int) -> float:
    """A 0-1000 coordinate as a pixel position (the centre of the pixel it names)."""
    return round(coord * size / 1000.0, 2)


__all__ = ["COLUMNS", "RunSource", "dataset_root", "pixel", "run_sources"]
