"""`oval export coco|fiftyone|labelstudio` and `oval golden import-labelstudio`: labels to and from review tools."""

from __future__ import annotations

import os
from typing import Annotated

import typer

from oval.cli.apps import command_group
from oval.cli.errors import fail
from oval.cli.reports import ALLOW_PARTIAL, check_complete, snapshot_callback
from oval.mixtures.paths import NoCommonRoot
from oval.paths import display_path
from oval.reports.runs import ReportError

export_app = command_group("Export a run's labels to review and training tools.")
# One snapshot of each run's markers, as a report reads: the shards the completeness check saw are the shards
# exported, and a compacted run's state is checked once (seconds at the paper's 40,625 shards), not per read.
export_app.callback()(snapshot_callback)

VERDICTS = Annotated[
    str,
    typer.Option(
        metavar="accept|reject|skip|all",
        help="Which objects: the accepted ones (default), one other verdict, or all (negatives included).",
    ),
]


def _env_path(path: str) -> str:
    """An absolute folder for an environment variable, written `$PWD/...` when it is under the current one."""
    shown = display_path(path)
    return shown if os.path.isabs(shown) else f"$PWD/{shown}"


def _verdicts(value: str) -> tuple[str, ...] | None:
    choices = ("accept", "reject", "skip")
    if value == "all":
        return None
    if value not in choices:
        fail(f"--verdict {value!r}: choose accept, reject, skip or all")
    return (value,)


@export_app.command("coco")
def export_coco(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories to export.")],
    out: Annotated[str, typer.Option(metavar="FILE", help="COCO JSON file to write (local path or s3://).")],
    verdict: VERDICTS = "accept",
    masks: Annotated[
        bool, typer.Option(help="Add each object's mask as COCO RLE (from the run's proposals table).")
    ] = False,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """COCO instances JSON: one category per label, the anchor as a keypoint, boxes (and masks)."""
    from oval.interchange.coco import write_coco

    banner = check_complete(runs, allow_partial)
    try:
        done = write_coco(runs, out, _verdicts(verdict), masks=masks, partial=banner)
    except (ReportError, NoCommonRoot, OSError) as exc:
        fail(exc)
    typer.echo(
        f"{done.annotations} objects on {done.images} images, {done.categories} categories -> {done.path} "
        f"(file_name relative to {display_path(done.image_root)})"
    )


@export_app.command("fiftyone")
def export_fiftyone(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories to export.")],
    out: Annotated[str, typer.Option(metavar="DIR", help="Folder for FiftyOne's COCO detection dataset layout.")],
    verdict: VERDICTS = "all",
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """A FiftyOne COCODetectionDataset folder: labels.json (the COCO export, with masks) and data/, a link to
    the images, so `fo.Dataset.from_dir(DIR, fo.types.COCODetectionDataset)` opens it as it is."""
    from oval.interchange.coco import write_fiftyone_dir

    banner = check_complete(runs, allow_partial)
    try:
        done = write_fiftyone_dir(runs, out, _verdicts(verdict), partial=banner)
    except (ReportError, NoCommonRoot, OSError, ValueError) as exc:
        fail(exc)
    typer.echo(
        f"{done.annotations} objects on {done.images} images -> {display_path(done.path)}, "
        f"{display_path(os.path.join(out, 'data'))} -> {display_path(done.image_root)}"
    )
    typer.echo(
        f'open it: fo.Dataset.from_dir(dataset_dir="{display_path(out)}", dataset_type=fo.types.COCODetectionDataset, '
        'label_types=["detections", "segmentations", "keypoints"])'
    )


@export_app.command("labelstudio")
def export_labelstudio(
    source: Annotated[str, typer.Argument(metavar="RUN|GOLDEN", help="A run directory or a golden folder.")],
    out: Annotated[str, typer.Option(metavar="DIR", help="Folder for tasks.json and labeling-config.xml.")],
    url_prefix: Annotated[
        str | None,
        typer.Option(
            metavar="URL",
            help="Image URLs under this prefix; default Label Studio's local-files endpoint (see docs/reports.md).",
        ),
    ] = None,
    verdict: VERDICTS = "all",
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """Label Studio tasks with OVAL's objects as predictions (anchor keypoints with label, description,
    verdict and reason per region), and the labeling config to create the project with."""
    from oval.interchange.labelstudio import golden_tasks, run_tasks, write_project
    from oval.reports.golden import GOLDEN_CSV, GOLDEN_PARQUET, GoldenError

    is_golden = any(os.path.exists(os.path.join(source, name)) for name in (GOLDEN_CSV, GOLDEN_PARQUET))
    try:
        if is_golden:
            task_list, root = golden_tasks(source, url_prefix), source
        else:
            check_complete([source], allow_partial)
            root, task_list = run_tasks(source, _verdicts(verdict), url_prefix)
        done = write_project(out, task_list)
    except (ReportError, GoldenError, NoCommonRoot, OSError) as exc:
        fail(exc)
    typer.echo(f"{done.objects} objects on {done.tasks} images -> {done.tasks_path} and {done.config_path}")
    if not url_prefix:
        typer.echo(
            "images as local files: start Label Studio with LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED=true and "
            f'LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT="{_env_path(root)}", and add a local-files storage on '
            "that folder (or the folder of the images) to the project"
        )


def golden_import_labelstudio(
    export: Annotated[str, typer.Argument(metavar="EXPORT.json", help="Label Studio JSON export of the tasks.")],
    golden: Annotated[str, typer.Option(metavar="DIR", help="The golden folder the tasks were exported from.")],
) -> None:
    """Fill a golden set's human_correct from a Label Studio review of its `oval export labelstudio` tasks."""
    from oval.interchange.labelstudio import import_review
    from oval.reports.golden import GoldenError

    try:
        answered, empty = import_review(export, golden)
    except (GoldenError, OSError) as exc:
        fail(exc)
    typer.echo(f"{answered} objects answered from {export}, {empty} still empty -> {golden}")
