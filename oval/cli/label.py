"""`oval label` and `oval resume`: label a dataset into a run directory, computing what is not committed yet."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from oval.cli.help import described
from oval.config import RunConfig, build_config, load_models_config
from oval.datasets import DatasetError, resolve_root
from oval.home import default_path
from oval.paths import display_path
from oval.pipeline.run import label, load_run
from oval.pipeline.summary import RunSummary
from oval.pipeline.worker import MACHINE_ERRNOS, machine_fault, parse_fault
from oval.rundir import RunConflict, shard_name

# The options `label` and `resume` share.
Quiet = Annotated[
    bool, typer.Option("--quiet", "-q", help="No progress and no summary table; errors are still printed.")
]
AsJson = Annotated[
    bool, typer.Option("--json", help="Print the summary as one JSON object (also in RUN/summary.json).")
]
DatasetChanged = Annotated[
    bool,
    typer.Option(
        "--dataset-changed",
        help="Go on when images this run labelled are no longer listed under the same config, deleting what was "
        "computed from them (without it such a run stops before it deletes anything).",
    ),
]


def print_summary(s: RunSummary, console: Console) -> None:
    table = Table(title=f"OVAL run: {s.run_dir}", show_header=False)
    table.add_column(no_wrap=True)
    # Folded, never cut: a path cut with an ellipsis (the annotations, a failed shard's) cannot be copied.
    table.add_column(overflow="fold")
    table.add_row("images", f"{s.images} ({s.images_labeled} with objects, {s.failed_images} failed)")
    table.add_row("objects", f"{s.objects} ({s.objects_per_image:.1f} per image)")
    share = (lambda n: f"{n} ({100.0 * n / s.objects:.1f}%)") if s.objects else str
    table.add_row("accepted", share(s.accept))
    table.add_row("rejected", share(s.reject))
    table.add_row("skipped", share(s.skip))
    failed = ", ".join(
        f"{stage}/{kind}: {n}" for stage, kinds in s.failed_records.items() for kind, n in kinds.items()
    )
    table.add_row("failed records", failed or "none")
    table.add_row("stage seconds", "  ".join(f"{k} {v:.1f}" for k, v in s.seconds_per_stage.items()))
    table.add_row("wall seconds", f"{s.wall_seconds:.1f} ({s.shards_run} of {s.shards} shards computed)")
    if s.corrupt_recomputed:
        table.add_row("recomputed", f"{s.corrupt_recomputed} corrupt shard file(s)")
    if s.failed_shards:
        table.add_row("failed shards", "\n".join(s.failed_shards))
    table.add_row("annotations", f"{s.run_dir}/annotations/*.parquet")
    console.print(table)


def label_command(
    dataset: Annotated[str, typer.Argument(metavar="DATASET", help="Dataset name (see `oval datasets`), e.g. demo.")],
    proposer: Annotated[
        str,
        typer.Option(
            metavar="sparse|dense",
            help=described(RunConfig, "proposer", "sparse: the detector; dense: the segmentor."),
        ),
    ] = "sparse",
    run_dir: Annotated[
        str | None,
        typer.Option(metavar="DIR", help=described(RunConfig, "run_dir", "Default: runs/<dataset>-<proposer>.")),
    ] = None,
    root: Annotated[
        str | None,
        typer.Option(metavar="DIR", help=described(RunConfig, "root", "Default: the reader's environment variable.")),
    ] = None,
    limit: Annotated[int | None, typer.Option(metavar="N", help=described(RunConfig, "limit"))] = None,
    frame_step: Annotated[int | None, typer.Option(metavar="N", help=described(RunConfig, "frame_step"))] = None,
    min_travel: Annotated[float | None, typer.Option(metavar="M", help=described(RunConfig, "min_travel"))] = None,
    exclude: Annotated[
        list[str] | None, typer.Option(metavar="FILE", help=described(RunConfig, "exclude", "Repeatable."))
    ] = None,
    shard_size: Annotated[int | None, typer.Option(metavar="N", help=described(RunConfig, "shard_size"))] = None,
    config: Annotated[
        str | None, typer.Option(metavar="FILE", help="YAML or JSON file with RunConfig values.")
    ] = None,
    adapters: Annotated[str | None, typer.Option(metavar="fake|real", help=described(RunConfig, "adapters"))] = None,
    models_config: Annotated[
        str | None,
        typer.Option(metavar="FILE", help="YAML file naming the model files and endpoints (adapters real)."),
    ] = None,
    ray_address: Annotated[
        str | None,
        typer.Option(
            metavar="ADDR", help=described(RunConfig, "ray_address", "The RAY_ADDRESS variable counts as given.")
        ),
    ] = None,
    plan_only: Annotated[
        bool,
        typer.Option(
            "--plan",
            help="List the dataset and print what a run would compute and delete; starts no Ray, deletes nothing.",
        ),
    ] = False,
    dataset_changed: DatasetChanged = False,
    quiet: Quiet = False,
    as_json: AsJson = False,
) -> None:
    """Label DATASET: propose, anchor, describe, judge and pool every object, then write `annotations/`."""
    console = Console(stderr=True, quiet=quiet)
    try:
        run = build_config(
            {
                "dataset": dataset,
                "proposer": proposer,
                "root": resolve_root(dataset, root),
                "run_dir": run_dir or default_path(f"runs/{dataset}-{proposer}"),
                "limit": limit,
                "frame_step": frame_step,
                "min_travel": min_travel,
                "exclude": exclude or None,
                "shard_size": shard_size,
                "ray_address": ray_address,
                "adapters": adapters,
                "models": load_models_config(models_config) if models_config else None,
            },
            config,
        )
        summary = label(run, console, plan_only=plan_only, dataset_changed=dataset_changed)
    except KeyboardInterrupt:
        _interrupted(run.run_dir)
    except (DatasetError, RunConflict, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)  # one unwrapped line, whatever the terminal width
        raise typer.Exit(2) from exc
    except OSError as exc:
        _machine_fault(exc, run.run_dir)
    if summary.planned is not None:
        print_plan(summary)
        return
    finish(summary, run, quiet, as_json)


def print_plan(summary: RunSummary) -> None:
    """What `oval label --plan` found: the frames listed, and per stage the shards a run would compute."""
    typer.echo(f"{summary.run_dir}: {summary.images} frames in {summary.shards} shards")
    for stage, reasons in (summary.planned or {}).items():
        todo = sum(reasons.values())
        why = ", ".join(f"{n} {reason}" for reason, n in sorted(reasons.items()))
        typer.echo(f"  {stage:<9} {todo} of {summary.shards} shards to compute" + (f" ({why})" if why else ""))
    for line in [*summary.repaired, *summary.superseded]:
        typer.echo(line)
    if summary.stops:
        typer.echo(
            f"a run stops before deleting any of them ({summary.stops}), unless given --dataset-changed; "
            "this plan deleted none of them"
        )
    elif summary.superseded:
        typer.echo("a run deletes those shards; this plan deleted none of them")


def fault_lines(faults: list[str], run_dir: str) -> list[str]:
    """One line per kind of machine fault ('what<TAB>table/shard<TAB>file' each), with what to do about it."""
    by_kind: dict[str, list[tuple[str, str]]] = {}
    for fault in faults:
        what, table, shard_id, where = parse_fault(fault)
        by_kind.setdefault(what, []).append((f"{table}/{shard_name(shard_id)}", where))
    lines = []
    for what, shards in sorted(by_kind.items()):
        first, where = sorted(shards)[0]
        more = f" and {len(shards) - 1} more shard(s)" if len(shards) > 1 else ""
        fix = "free space" if "space" in what or "quota" in what else "make it writable"
        # The file is named only when it lies outside the run directory (e.g. a temp dir on another disk).
        outside = f" ({where})" if where and not where.startswith(run_dir) else ""
        shown = display_path(run_dir)
        lines.append(
            f"error: {what} writing {first}{more} under {shown}{outside}; {fix} and run `oval resume {shown}`"
        )
    return lines


def _machine_fault(exc: OSError, run_dir: str) -> None:
    """A fault of the machine met by the driver itself: one line for the user, the traceback in logs/."""
    fault = machine_fault(exc)
    if fault is None:  # storage the run cannot reach at all (no such bucket, endpoint down): one line too
        log = _log_traceback(exc, run_dir) if "://" not in run_dir else None
        typer.echo(f"error: {display_path(run_dir)}: {exc}" + (f" (traceback in {log})" if log else ""), err=True)
        raise typer.Exit(2) from exc
    what = MACHINE_ERRNOS[fault.errno]
    log = _log_traceback(exc, run_dir)
    typer.echo(
        f"error: {what} writing {fault.filename or run_dir}; fix it and run `oval resume {display_path(run_dir)}`"
        + (f" (traceback in {log})" if log else ""),
        err=True,
    )
    raise typer.Exit(1) from exc


def _log_traceback(exc: BaseException, run_dir: str) -> str | None:
    import os
    import tempfile
    import traceback

    text = "".join(traceback.format_exception(exc))
    for folder in (os.path.join(run_dir, "logs"), tempfile.gettempdir()):  # the run's disk may be the full one
        try:
            os.makedirs(folder, exist_ok=True)
            path = os.path.join(folder, "oval-error.log")
            with open(path, "a") as f:
                f.write(text)
            return path
        except OSError:
            continue
    return None


def _interrupted(run_dir: str) -> None:
    typer.echo(
        f"interrupted: every committed shard is kept; `oval resume {display_path(run_dir)}` (or the same command) "
        "finishes the rest",
        err=True,
    )
    raise typer.Exit(130)


def finish(summary: RunSummary, run: RunConfig, quiet: bool = False, as_json: bool = False) -> None:
    """Print the summary (a table, one JSON object, or nothing); exit 1 if the machine refused writes, shards
    are unfinished or a stage failed too many of its records. The reasons for exit 1 are printed even when quiet."""
    console = Console(stderr=True)
    if as_json:
        typer.echo(json.dumps(summary.to_dict()))
    elif not quiet:
        print_summary(summary, Console())
    if summary.faults:
        for line in fault_lines(summary.faults, summary.run_dir):
            typer.echo(line, err=True)
        raise typer.Exit(1)
    if summary.fenced:
        console.print(
            f"[red]{summary.fenced} commit(s) refused: another `oval` process took {summary.run_dir} over while "
            "this one ran[/red]"
        )
        raise typer.Exit(1)
    if summary.failed_shards or summary.shards_incomplete:
        console.print(
            f"[red]{summary.shards_incomplete} of {summary.shards} shards are not finished; "
            f"`oval status {summary.run_dir}` says why, `oval resume {summary.run_dir}` continues[/red]"
        )
        raise typer.Exit(1)
    over = [
        (stage, failed, records)
        for stage, failed, records in summary.failed_shares()
        if records and failed / records > run.max_failed_fraction
    ]
    for stage, failed, records in over:
        unit = "images" if stage == "propose" else "objects"
        console.print(
            f"[red]{stage}: {failed} of {records} {unit} failed ({failed / records:.1%}, more than "
            f"max_failed_fraction {run.max_failed_fraction:.0%}); see {summary.run_dir}/errors/[/red]",
            soft_wrap=True,
        )
    if over:
        raise typer.Exit(1)


def resume_command(
    run_dir: Annotated[str, typer.Argument(metavar="RUN", help="Run directory made by `oval label`.")],
    failed_only: Annotated[
        bool, typer.Option("--failed-only", help="Only retry the records and shards that failed.")
    ] = False,
    config: Annotated[
        str | None,
        typer.Option(metavar="FILE", help="YAML or JSON file whose values override the run's stored config."),
    ] = None,
    ray_address: Annotated[
        str | None,
        typer.Option(
            metavar="ADDR",
            help="Ray cluster to run on instead of the one run.json names (a cluster started again elsewhere).",
        ),
    ] = None,
    dataset_changed: DatasetChanged = False,
    quiet: Quiet = False,
    as_json: AsJson = False,
) -> None:
    """Continue a run from its run.json: compute what is missing and retry what failed.

    Without --failed-only it also finishes shards a crash left undone; with it, only failed records are
    retried and merged into their shards (and the stages after them are brought up to date).
    """
    console = Console(stderr=True, quiet=quiet)
    try:
        run = load_run(run_dir, config, ray_address)
        summary = label(run, console, retry_failed=True, failed_only=failed_only, dataset_changed=dataset_changed)
    except KeyboardInterrupt:
        _interrupted(run.run_dir)
    except (DatasetError, RunConflict, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    except OSError as exc:
        _machine_fault(exc, run.run_dir)
    finish(summary, run, quiet, as_json)
