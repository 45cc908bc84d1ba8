"""`oval status`: what a run has done, what failed and why, and what to run next."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console

from oval.cli.tables import print_blocks, table_console
from oval.pipeline.status import RunStatus, run_status
from oval.rundir import RunConflict


def print_status(status: RunStatus, console: Console) -> None:
    # In blocks that fit the terminal, stage names and counts whole: one table squeezed into 60 columns cut
    # them ("propo…", "descr…") to leave room for the text columns, which are "-" on a healthy run.
    rows = []
    for s in status.stages:
        kinds = ", ".join(f"{k}: {n}" for k, n in sorted(s.records_failed.items())) or "-"
        why = ", ".join(f"{r} ({n})" for r, n in s.pending_reasons.items()) or "-"
        rows.append([s.stage, f"{s.done}/{s.shards}", str(s.failed), str(s.pending), str(s.rows), kinds, why])
    title = f"{status.run_dir}  ({status.dataset}, {status.proposer}, {status.shards} shards)"
    numbers = [(c, "right") for c in ("done", "failed", "pending", "rows")]
    print_blocks(
        console, title, [("stage", "left")], [*numbers, ("failed records", "left"), ("why pending", "left")], rows
    )
    for s in status.stages:
        for fact, shards in sorted(s.runtime.items()):  # how the models actually ran, e.g. on which provider
            console.print(f"{s.stage} ran {fact} ({shards} shard(s))", highlight=False)
    for line in status.failed_shards:
        console.print(f"[red]failed[/red] {line}", highlight=False)
    for line in status.corrupt:
        console.print(f"[yellow]corrupt[/yellow] {line}", highlight=False)
    for rel in status.unnamed[:20]:
        console.print(f"[yellow]not committed[/yellow] {rel}: no commit marker names this file", highlight=False)
    if len(status.unnamed) > 20:
        console.print(f"[yellow]not committed[/yellow] ... and {len(status.unnamed) - 20} more")
    console.print(status.next_step(), highlight=False)


def status_command(
    run_dir: Annotated[str, typer.Argument(metavar="RUN", help="Run directory made by `oval label`.")],
    verify: Annotated[bool, typer.Option(help="Also check every committed file against its sha256.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the status as JSON.")] = False,
) -> None:
    """Per stage: shards done / failed / pending, records failed by kind, and what to run next.

    Exits 0 when the run is complete, 1 when it is not (or a table folder holds files no marker names)."""
    try:
        status = run_status(run_dir, verify=verify)
    except (RunConflict, ValueError) as exc:  # not a run, or a run.json that does not validate: say which
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    except OSError as exc:  # the machine refused a read (permissions, an unreachable bucket)
        typer.echo(f"error: {run_dir}: {exc}", err=True)
        raise typer.Exit(1) from exc
    if as_json:
        typer.echo(json.dumps(status.to_dict(), indent=1))
    else:
        print_status(status, table_console(160))
    if not status.complete or status.unnamed:
        raise typer.Exit(1)
