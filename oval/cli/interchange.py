"""`oval export coco|labelstudio` and `oval golden import-labelstudio`: labels to and from review tools."""

from __future__ import annotations

from typing import Annotated

import typer

from oval.cli.errors import fail
from oval.cli.reports import ALLOW_PARTIAL, check_complete
from oval.mixtures.paths import NoCommonRoot
from oval.reports.runs import ReportError

export_app = typer.Typer(help="Export a run's labels to review and training tools.", no_args_is_help=True)

VERDICTS = Annotated[
    str,
    typer.Option(
        metavar="accept|reject|skip|all",
        help="Which objects: the accepted ones (default), one other verdict, or all (negatives included).",
    ),
]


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
    from oval.interchange.coco import coco_document, write_coco
    from oval.interchange.objects import read_objects

    banner = check_complete(runs, allow_partial)
    try:
        found = read_objects(runs, _verdicts(verdict))
        document = coco_document(found, masks=masks)
        if banner:
            document["info"]["partial"] = banner
        path = write_coco(document, out)
    except (ReportError, NoCommonRoot, OSError) as exc:
        fail(exc)
    typer.echo(
        f"{len(document['annotations'])} objects on {len(document['images'])} images, "
        f"{len(document['categories'])} categories -> {path} (file_name relative to {found.image_root})"
    )
