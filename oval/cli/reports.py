"""`oval golden ...` and `oval report ...`: golden sets and the DuckDB reports."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from oval.cli.apps import command_group
from oval.cli.errors import fail
from oval.cli.tables import print_blocks, table_console
from oval.home import default_path, missing_default
from oval.reports.agreement import (
    INTERVALS_NOTE,
    AgreementReport,
    cell,
    fmt,
    golden_report,
    write_json_report,
    write_report,
)
from oval.reports.metrics import METRICS
from oval.reports.runs import (
    PartialRun,
    ReportError,
    checks_beside,
    confirmed,
    forget,
    one_snapshot,
    require_complete,
)

T = TypeVar("T")
golden_app = command_group("Golden sets: human verdicts to measure the judge against.")
report_app = command_group("Reports over runs and golden sets, computed with DuckDB.")

DEMO_RUNS = ["runs/demo-sparse", "runs/demo-dense"]  # under OVAL_HOME when set


@golden_app.callback()
@report_app.callback()
def snapshot_callback(ctx: typer.Context) -> None:
    """Each report reads one snapshot of its runs' markers: the shards it checks are the shards it reads."""
    ctx.with_resource(one_snapshot())


ALLOW_PARTIAL = typer.Option(
    "--allow-partial", help="Report over the complete shards of an unfinished run (said on the first line)."
)


def check_complete(runs: list[str], allow_partial: bool) -> str | None:
    """Say on the first line when a run is not complete; exit 1 unless `allow_partial`. Returns the banner."""
    try:
        lines = require_complete(runs, allow_partial)
    except PartialRun as exc:
        lines = str(exc).splitlines()
        typer.echo(f"PARTIAL: {len([x for x in lines if not x.startswith(' ')])} run(s) not complete", err=True)
        for line in lines:
            typer.echo(line, err=True)
        typer.echo(
            "error: refusing to report over an incomplete run; finish it with `oval resume RUN`, "
            "or pass --allow-partial to report over its complete shards",
            err=True,
        )
        raise typer.Exit(1) from exc
    except ReportError as exc:
        fail(exc)
    if not lines:
        return None
    banner = f"PARTIAL: covers only the complete shards; {'; '.join(x for x in lines if not x.startswith(' '))}"
    typer.echo(banner, err=True)
    return banner


def checked(make: Callable[[], T]) -> T:
    """`make()` (a report's completeness check and its computation) with each compacted run's state check on a
    thread beside it (`runs.checks_beside`), so that the stat of every marker and shard file and the report's
    query take the time of the longer one instead of both. What `make()` gave or raised stands only when
    every check confirms its run is as it was compacted; otherwise `make()` runs again over what changed."""
    with checks_beside():
        try:
            made = make()
        except Exception:  # an error found in what a stale compaction gave is not the report's to raise
            if confirmed():
                raise
        else:
            if confirmed():
                return made
    forget()
    return make()


def with_banner(markdown: str, banner: str | None) -> str:
    return f"> **{banner}**\n\n{markdown}" if banner else markdown


def print_metrics(report: AgreementReport, console: Console, first: str = "slice") -> None:
    rows = [[name, *(cell(row, m, "\n") for m in METRICS)] for name, row in report.rows()]
    print_blocks(console, report.title, [(first, "left")], [(m, "right") for m in METRICS], rows)
    console.print(INTERVALS_NOTE)


@golden_app.command("export")
def golden_export(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories to sample from.")],
    out: Annotated[str, typer.Option(metavar="DIR", help="Golden folder to write.")],
    images: Annotated[
        int,
        typer.Option(
            metavar="N", help="Images to sample, stratified by dataset; each brings every run's objects on it."
        ),
    ] = 100,
    seed: Annotated[int, typer.Option(metavar="N", help="Sampling seed.")] = 0,
    per_dataset: Annotated[
        str | None,
        typer.Option(
            metavar="D=N,...",
            help=(
                "Images per dataset instead of --images, e.g. the paper's protocol: "
                '"coco=30, navila=30, nuscenes=25, grandtour=15".'
            ),
        ),
    ] = None,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """Sample whole images from runs into a golden folder for humans to judge (golden.csv + overlays)."""
    from oval.reports.golden import export_golden, parse_per_dataset

    check_complete(runs, allow_partial)
    try:
        counts = parse_per_dataset(per_dataset) if per_dataset is not None else None
        rows = export_golden(runs, out, images, seed, counts)
    except (ReportError, ValueError) as exc:
        fail(exc)
    n_images = len({r.image_id for r in rows})
    typer.echo(f"{len(rows)} objects on {n_images} images -> {os.path.join(out, 'golden.csv')}")
    typer.echo(
        f"fill human_correct (see {os.path.join(out, 'HOWTO.txt')}), then: oval report golden RUN --golden {out}"
    )


@golden_app.command("demo")
def golden_demo(
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Golden folder to write. Default: golden/demo.")
    ] = None,
    runs: Annotated[
        list[str] | None,
        typer.Option("--run", metavar="RUN", help="Demo runs to sample (default: runs/demo-sparse, runs/demo-dense)."),
    ] = None,
    images: Annotated[int, typer.Option(metavar="N", help="Images to sample.")] = 100,
    seed: Annotated[int, typer.Option(metavar="N", help="Sampling seed.")] = 0,
) -> None:
    """The demo's golden set: "human" verdicts read off the demo's ground truth."""
    from oval.reports.golden import demo_golden

    out = out or default_path("golden/demo")
    runs = runs or [default_path(r) for r in DEMO_RUNS if os.path.isdir(default_path(r))]
    if not runs:
        fail(ReportError(missing_default("runs/demo-sparse", "--run RUN (run `make label` first)")))
    try:
        rows = demo_golden(runs, out, images, seed)
    except (ReportError, ValueError, FileNotFoundError) as exc:
        fail(exc)
    good = sum(bool(r.human_correct) for r in rows)
    typer.echo(
        f"{len(rows)} objects on {len({r.image_id for r in rows})} images from {', '.join(runs)}; "
        f"{good} ({100.0 * good / len(rows):.1f}%) correct -> {os.path.join(out, 'golden.csv')}"
    )


@report_app.command("golden")
def report_golden(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories whose verdicts are measured.")],
    golden: Annotated[str, typer.Option(metavar="DIR", help="Golden folder (golden.csv or golden.parquet).")],
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Folder for golden.md / golden.json; default RUN/reports.")
    ] = None,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """Agreement, kappa, MCC, balanced accuracy, recalls and precision of the judge against human labels."""
    try:
        banner, report = checked(lambda: (check_complete(runs, allow_partial), golden_report(runs, golden)))
    except (ReportError, ValueError) as exc:
        fail(exc)
    print_metrics(report, table_console(200))
    data = {**report.to_dict(), "partial": banner}
    md, js = write_report(
        out or os.path.join(runs[0], "reports"), "golden", with_banner(report.markdown(), banner), data
    )
    typer.echo(f"wrote {md} and {js}")


@report_app.command("judge-ablation")
def report_judge_ablation(
    golden: Annotated[
        str | None, typer.Option(metavar="DIR", help="Golden folder with human verdicts. Default: golden/demo.")
    ] = None,
    variants: Annotated[
        str | None, typer.Option(metavar="NAMES", help="Comma-separated variants (default: all); see the README.")
    ] = None,
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Folder for judge-ablation.md / .json; default GOLDEN/reports.")
    ] = None,
    adapters: Annotated[
        str,
        typer.Option(
            metavar="fake|real", help="Which judge: the demo's fake, or the judge endpoint of --models-config."
        ),
    ] = "fake",
    models_config: Annotated[
        str | None, typer.Option(metavar="FILE", help="Models config with a judge endpoint (for --adapters real).")
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option(metavar="ADDR", help="Existing Ray cluster (else RAY_ADDRESS, else local).")
    ] = None,
) -> None:
    """Re-run the judge on the golden objects under each variant (Ray-parallel, cached) and compare them.

    Exits 1 when some objects could not be judged (after the judge's retries): the report says which variants
    are incomplete, and the next run retries exactly those variants."""
    from oval.ablation.run import run_ablation
    from oval.ablation.variants import (
        ABLATION_COLUMNS,
        LEAD_METRIC,
        VARIANTS,
        JudgeBackend,
        ablation_markdown,
        ablation_report,
        versus_base,
    )
    from oval.config import ModelsConfig, load_models_config

    if golden is None:
        golden = default_path("golden/demo")
        if not os.path.isdir(golden):
            fail(ReportError(missing_default("golden/demo", "--golden DIR (or run `make golden-demo`)")))
    if adapters not in ("fake", "real"):
        fail(ValueError(f"--adapters {adapters!r}: choose fake or real"))
    names = [v.strip() for v in variants.split(",") if v.strip()] if variants else list(VARIANTS)
    try:
        models = ModelsConfig.model_validate(load_models_config(models_config)) if models_config else ModelsConfig()
        backend = JudgeBackend(adapters=adapters, models=models)
        result = run_ablation(golden, names, ray_address, backend)
        report = ablation_report(golden, result.verdicts)
    except (ReportError, ValueError) as exc:
        fail(exc)
    banner = None
    if result.failed:
        report["failed"] = {
            name: dict(Counter(e["error_kind"] for e in errors)) for name, errors in result.failed.items()
        }
        parts = [f"{name}: {len(errors)} object(s)" for name, errors in result.failed.items()]
        banner = f"INCOMPLETE: the judge failed on some objects ({'; '.join(parts)}); rerun to retry them"
        report["partial"] = banner
        typer.echo(banner, err=True)
        for name, errors in result.failed.items():
            typer.echo(f"  {name}: {errors[0]['error_kind']}: {errors[0]['message'][:200]}", err=True)
    rows = [
        [row["variant"] + (" (incomplete)" if row["variant"] in result.failed else ""), row["change"]]
        + [fmt(row[c]) for c in ABLATION_COLUMNS]
        + list(versus_base(row))
        for row in report["variants"]
    ]
    columns = [("change", "left"), *((c, "right") for c in ABLATION_COLUMNS)]
    columns += [(f"{LEAD_METRIC} vs base", "right"), ("significant", "left")]
    console = table_console(220)
    title = f"Judge ablation on {golden} ({report['golden_objects']} judged objects, {adapters} judge)"
    print_blocks(console, title, [("variant", "left")], columns, rows)
    console.print(f"vs base: {report['significance']['test']} ({report['significance']['resamples']} resamples)")
    folder = out or os.path.join(golden, "reports")
    md, js = write_report(folder, "judge-ablation", with_banner(ablation_markdown(report), banner), report)
    cached = len(names) - len(result.computed)
    typer.echo(f"{len(result.computed)} variant(s) computed, {cached} from cache; wrote {md} and {js}")
    if result.failed:
        raise typer.Exit(1)


def print_stats_tables(
    report: dict[str, Any], columns: tuple[str, ...], console: Console, dataset: str | None = None
) -> None:
    """The counts, a column per dataset and proposer and a line per count, then each one's top rejection
    reasons. As one row per dataset and proposer with the reasons beside them, an 80-column terminal left the
    ten counts a few characters each, and a paper-scale count came out as `10,70…`."""
    rows = report["rows"]
    if not rows:
        console.print("no frames to count" + (f" in dataset {dataset!r}" if dataset else ""), highlight=False)
        return
    console.print("[italic]Objects per dataset and proposer[/italic]")  # a table title wraps to its width
    table = Table(box=box.SIMPLE_HEAD)
    table.add_column("")
    for row in rows:  # a count is folded onto a second line before it is ever cut short
        table.add_column(f"{row['dataset']}\n{row['proposer']}", justify="right", overflow="fold")
    for c in columns:
        if c not in ("dataset", "proposer"):
            table.add_row(c.replace("_", " "), *(fmt(row[c]) for row in rows))
    console.print(table)
    for k, row in enumerate(r for r in rows if r["top_rejection_reasons"]):
        if k:
            console.print()
        reasons = Table(
            title=f"top rejection reasons, {row['dataset']} {row['proposer']}",
            title_justify="left",
            box=None,
            show_header=False,
        )
        reasons.add_column(justify="right")
        reasons.add_column(overflow="fold")
        for r in row["top_rejection_reasons"]:
            reasons.add_row(str(r["n"]), r["reason"])
        console.print(reasons)


@report_app.command("stats")
def report_stats(
    runs: Annotated[list[str], typer.Argument(metavar="RUN", help="Run directories.")],
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Folder for stats.md / stats.json; default RUN/reports.")
    ] = None,
    dataset: Annotated[str | None, typer.Option(metavar="NAME", help="Only this dataset.")] = None,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """Per dataset and proposer: frames, failed images, accepted / rejected objects, objects per labeled image, top
    rejection reasons."""
    from oval.reports.stats import COLUMNS, stats_markdown, stats_report

    try:
        banner, report = checked(lambda: (check_complete(runs, allow_partial), stats_report(runs, dataset)))
    except (ReportError, ValueError) as exc:
        fail(exc)
    print_stats_tables(report, COLUMNS, table_console(200), dataset)
    report["partial"] = banner
    folder = out or os.path.join(runs[0], "reports")
    md, js = write_report(folder, "stats", with_banner(stats_markdown(report), banner), report)
    typer.echo(f"wrote {md} and {js}")


@report_app.command("view")
def report_view(
    run: Annotated[str, typer.Argument(metavar="RUN", help="Run directory.")],
    images: Annotated[int, typer.Option(metavar="N", help="Sample images to draw.")] = 24,
    seed: Annotated[int, typer.Option(metavar="N", help="Sampling seed.")] = 0,
    out: Annotated[
        str | None, typer.Option(metavar="FILE", help="HTML file to write; default RUN/reports/view.html.")
    ] = None,
    image: Annotated[
        str | None, typer.Option(metavar="IMAGE_ID", help="Draw only this image (its id, as the page shows it).")
    ] = None,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """A self-contained HTML page to review labels: sample images with boxes, anchors, labels and reasons,
    filters by verdict, label, dataset and proposer, and summary plots."""
    from oval.reports.view import write_view

    banner = check_complete([run], allow_partial)
    try:
        path = write_view(run, out, images, seed, banner, image)
    except (ReportError, ValueError) as exc:
        fail(exc)
    size = f" ({os.path.getsize(path) // 1024} KiB)" if "://" not in path else ""
    typer.echo(f"wrote {path}{size}; open it in a browser")


@report_app.command("leakage")
def report_leakage(
    run: Annotated[str, typer.Argument(metavar="RUN", help="Run directory.")],
    exclude: Annotated[
        list[str] | None, typer.Option(metavar="FILE", help="File listing excluded scenes (repeatable).")
    ] = None,
    defaults: Annotated[
        bool, typer.Option(help="Also check the lists OVAL ships or finds in the dataset root.")
    ] = True,
    out: Annotated[
        str | None, typer.Option(metavar="DIR", help="Folder for leakage.json; default RUN/reports.")
    ] = None,
    allow_partial: Annotated[bool, ALLOW_PARTIAL] = False,
) -> None:
    """Prove that no excluded scene reached any table of a run (exit 1 if one did)."""
    from oval.reports.leakage import leakage_report

    banner = check_complete([run], allow_partial)
    try:
        report = leakage_report(run, exclude or [], defaults)
        report["partial"] = banner
    except (ReportError, ValueError) as exc:
        fail(exc)
    for name, t in report["tables"].items():
        typer.echo(f"{name:<13} {t['leaked']:>7} of {t['rows']:>9} rows from excluded scenes")
    sources = ", ".join(f"{k} ({n})" for k, n in report["sources"].items())
    write_json_report(out or os.path.join(run, "reports"), "leakage", report)
    if report["leaked_rows"]:
        for e in report["examples"]:
            typer.echo(f"leaked: {e['image_path']} (scene {e['scene']})", err=True)
        typer.echo(f"LEAK: {report['leaked_rows']} rows from excluded scenes; patterns from {sources}", err=True)
        raise typer.Exit(1)
    typer.echo(f"no leakage: {report['patterns']} patterns from {sources}")
