"""`oval mix`, `oval mix stats` and `oval score`: training-task mixtures and how a model does on them."""

from __future__ import annotations

import json
import os
from typing import Annotated, Any

import click
import typer
from rich.console import Console
from typer.core import TyperGroup

from oval.cli.apps import command_group
from oval.cli.errors import fail
from oval.cli.help import described
from oval.cli.tables import print_blocks, table_console
from oval.config import MixConfig, RunConfig, load_config_file, validate_config
from oval.reports.agreement import fmt
from oval.reports.runs import ReportError
from oval.rundir import RunConflict


def _manifest(out: str) -> dict[str, Any]:
    from oval.rundir import RunStore

    store = RunStore.open(out, create=False)
    try:
        data = store.read_json("manifest.json")
    except ValueError as exc:
        raise ReportError(str(exc)) from exc
    if data is None:
        raise ReportError(f"{out}/manifest.json: not found; is {out} a mixture made by `oval mix`?")
    return data


def print_stats(stats: dict[str, Any], console: Console) -> None:
    # In blocks that fit the terminal, each quantity and number whole (see `print_blocks`).
    rows = [
        [row["quantity"], fmt(row["configured"]), fmt(row["realised"]), str(row["n"]), row["check"]]
        for row in stats["proportions"]
    ]
    q = stats["q"]
    rows.append(
        [
            "q per example (mean)",
            f"U[{q['configured'][0]}, {q['configured'][1]}] -> {q['expected_mean']:.3f}",
            fmt(q["mean"]),
            str(q["n"]),
            f"min {fmt(q['min'])} max {fmt(q['max'])}",
        ]
    )
    rows.append(
        [
            "per-object draw rate (before forcing)",
            fmt(stats["expected_draw_rate"]),
            fmt(stats["per_object_draw_rate"]),
            "",
            stats["draw_rate_check"],
        ]
    )
    rows.append(
        [
            "per-object corruption rate (after forcing)",
            fmt(stats.get("expected_corruption_rate")),
            fmt(stats["per_object_corruption_rate"]),
            f"{stats['forced_examples']} forced",
            stats.get("corruption_rate_check", "n/a"),
        ]
    )
    d = stats["displacement_ranges"]
    real = d["realised"]
    rows.append(
        [
            "displacement: jitter / edit / remove",
            f"<= {d['configured']['jitter_max']:.0f} / {d['configured']['edit'][0]:.0f}-"
            f"{d['configured']['edit'][1]:.0f} / >= {d['configured']['remove_min']:.0f}",
            " / ".join(
                "-" if r is None else f"{r[0]:.0f}-{r[1]:.0f}" for r in (real["jitter"], real["edit"], real["remove"])
            ),
            "",
            "n/a" if all(r is None for r in real.values()) else "disjoint" if d["disjoint"] else "OVERLAP",
        ]
    )
    for name, count in sorted(stats["violations"].items()) or [("invariant violations", 0)]:
        rows.append([name, "0", str(count), "", "ok" if count == 0 else "OFF"])
    numbers = [(c, "right") for c in ("configured", "realised", "n", "check")]
    print_blocks(console, f"Mixture: {stats['examples']} examples", [("quantity", "left")], numbers, rows)


def print_score(result: dict[str, Any], title: str, console: Console) -> None:
    """The score's metrics, in blocks that fit the terminal: every metric's name and value whole (one table,
    squeezed into 60 columns, cut them to `objects_per_exa…` and `data/demo/ground…`)."""
    rows = []
    if result["add"] is None:
        rows.append(["add", "r_pos, r_obj", "pass --truth: the paper scores ADD on ground truth"])
    else:
        rows += [["add", m, v if isinstance(v, str) else fmt(v)] for m, v in result["add"].items()]
    for part, block in result["add_pseudo"].items():
        rows += [[f"add vs pseudo-labels ({part})", m, fmt(v)] for m, v in block.items()]
    rows += [["edit_remove", m, fmt(v)] for m, v in result["edit_remove"].items()]
    rows += [["answers", problem, str(n)] for problem, n in result["problems"].items()]
    title = f"{title}: {result['scored']} of {result['examples']} examples scored"
    print_blocks(console, title, [("task", "left"), ("metric", "left")], [("value", "right")], rows)


class _BuildByDefault(TyperGroup):
    """`oval mix RUN... --out DIR` builds (the `build` subcommand); `oval mix stats DIR` is its own command,
    with its own help. A run directory that happens to be named like a subcommand still builds."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        first = args[0] if args else None
        is_run = first is not None and os.path.exists(os.path.join(first, "run.json"))
        if first is not None and not first.startswith("-") and (first not in self.commands or is_run):
            args = ["build", *args]
        return super().parse_args(ctx, args)


mix_app = command_group(
    "Training-task mixtures: `oval mix RUN... --out DIR` builds one, `oval mix stats DIR` checks it.",
    cls=_BuildByDefault,
)


@mix_app.command("stats")
def mix_stats_command(
    mixture: Annotated[str, typer.Argument(metavar="MIXTURE", help="A mixture folder made by `oval mix`.")],
) -> None:
    """The realised recipe beside the configured one (proportions, q, corruption rates), and the invariants."""
    try:
        manifest = _manifest(mixture)
    except ReportError as exc:
        fail(exc)
    from oval.mixtures.stats import mixture_stats

    try:
        stats = mixture_stats(mixture, manifest)
    except RunConflict as exc:
        fail(exc)
    print_stats(stats, table_console(160))


@mix_app.command("build")
def mix_command(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories made by `oval label`.")],
    out: Annotated[str | None, typer.Option(metavar="DIR", help="Mixture folder to write.")] = None,
    weighting: Annotated[
        str | None, typer.Option(metavar="default|sqrt|uniform", help=described(MixConfig, "weighting"))
    ] = None,
    seed: Annotated[int | None, typer.Option(metavar="S", help=described(MixConfig, "seed"))] = None,
    config: Annotated[
        str | None, typer.Option(metavar="FILE", help="YAML or JSON file with MixConfig values.")
    ] = None,
    ray_address: Annotated[
        str | None,
        typer.Option(
            metavar="ADDR", help=described(RunConfig, "ray_address", "The RAY_ADDRESS variable counts as given.")
        ),
    ] = None,
    allow_partial: Annotated[
        bool, typer.Option("--allow-partial", help="Build from the complete shards of unfinished runs.")
    ] = False,
    image_root: Annotated[
        str | None,
        typer.Option(
            metavar="DIR",
            help="Folder (or URI) the image paths are relative to; default: the deepest one holding every run's "
            "dataset root. Written in the manifest.",
        ),
    ] = None,
    absolute_paths: Annotated[
        bool, typer.Option("--absolute-paths", help="Write full image paths (or URIs) instead of relative ones.")
    ] = False,
) -> None:
    """Build ADD and EDIT-REMOVE training examples from labeled runs into a mixture folder (the default:
    `oval mix RUN... --out DIR` is `oval mix build RUN... --out DIR`)."""
    if out is None:
        fail(ValueError("--out is required: the mixture folder to write"))
    if image_root is not None and absolute_paths:
        fail(ValueError("--image-root and --absolute-paths exclude each other"))
    from oval.cli.reports import check_complete
    from oval.mixtures.driver import build_mixture
    from oval.reports.runs import one_snapshot
    from oval.rundir.commit import ShardCorrupt

    # One snapshot of each run's markers for the check and the build: the shards checked are the shards mixed,
    # and a compacted run's state is checked once (seconds at the paper's 40,625 shards), not per read.
    with one_snapshot():
        check_complete(runs, allow_partial)
        try:
            values = load_config_file(config) if config else {}
            flags = {k: v for k, v in {"weighting": weighting, "seed": seed}.items() if v is not None}
            cfg = validate_config(MixConfig, {**values, **flags}, config or "mixture config", set(flags))
            manifest = build_mixture(
                runs, out, cfg, ray_address=ray_address, image_root=image_root, absolute_paths=absolute_paths
            )
        except (ReportError, ValueError, FileNotFoundError, RunConflict, ShardCorrupt) as exc:
            fail(exc)
    stats = manifest["stats"]
    if stats["examples"] == 0:
        typer.echo(
            f"error: no examples: the runs {', '.join(runs)} have no accepted objects to build from "
            f"(see `oval report stats`); {out} holds an empty mixture",
            err=True,
        )
        raise typer.Exit(1)
    print_stats(stats, table_console(160))
    rate = stats["examples"] / manifest["seconds"] if manifest["seconds"] else 0.0
    typer.echo(
        f"{stats['examples']} examples in {manifest['shards']} shards ({manifest['shards_computed']} computed, "
        f"{manifest['seconds']:.1f} s, {rate:.0f} examples/s) -> {out}/conversations/*.jsonl, {out}/examples/*.parquet"
    )


def score_command(
    mixture: Annotated[str, typer.Argument(metavar="MIXTURE", help="Mixture folder made by `oval mix`.")],
    predictions: Annotated[
        str, typer.Argument(metavar="FILE", help='JSONL: {"id": example_id, "output": "<answer>"} per line.')
    ],
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Folder for score.json; default MIXTURE/reports.")
    ] = None,
    truth: Annotated[
        str | None,
        typer.Option(
            metavar="DATASET",
            help="Score ADD as the paper does, against this dataset's ground-truth instances (coco, nuimages, demo).",
        ),
    ] = None,
    root: Annotated[
        str | None, typer.Option(metavar="DIR", help="The --truth dataset's root (its annotation files).")
    ] = None,
    annotations: Annotated[
        list[str] | None,
        typer.Option(
            metavar="FILE", help="--truth coco: a COCO-style instances JSON instead (e.g. LVIS); repeatable."
        ),
    ] = None,
) -> None:
    """Score a model's answers on a mixture: ADD R_pos / R_obj / loops, EDIT-REMOVE decision and action metrics."""
    from oval.datasets.base import DatasetError
    from oval.datasets.truth import open_truth
    from oval.mixtures.score import score_mixture

    if (truth is None) != (root is None):
        fail(ReportError("--truth and --root go together: the dataset and the folder its annotations are in"))
    if annotations and truth is None:
        fail(ReportError("--annotations needs --truth coco --root DIR"))
    # An --annotations path is the user's (relative to the working directory), not the dataset root's.
    files = [a if "://" in a else os.path.abspath(a) for a in annotations] if annotations else None
    try:
        gt = open_truth(truth, root, files) if truth and root else None
        result = score_mixture(mixture, _manifest(mixture), predictions, gt)
    except (ReportError, DatasetError, OSError, RunConflict) as exc:
        fail(exc)
    print_score(result, f"{predictions} on {mixture}", table_console(120))
    folder = out or os.path.join(mixture, "reports")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "score.json")
    with open(path, "w") as f:
        json.dump(result, f, indent=1)
    typer.echo(f"wrote {path}")
