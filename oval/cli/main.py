"""The `oval` command line: thin typer commands that parse, build a config, and call the library."""

from __future__ import annotations

import typer

from oval.cli.label import label_command, resume_command
from oval.cli.mix import mix_command, score_command
from oval.cli.reports import golden_app, report_app
from oval.cli.status import status_command

app = typer.Typer(help="OVAL: open-vocabulary automatic labeling.", no_args_is_help=True, add_completion=False)
app.command("label")(label_command)
app.command("resume")(resume_command)
app.command("status")(status_command)
app.command("mix")(mix_command)
app.command("score")(score_command)
app.add_typer(golden_app, name="golden")
app.add_typer(report_app, name="report")


@app.command("datasets")
def datasets_command() -> None:
    """List the dataset readers, the layout each expects, and where it looks for its root."""
    from oval.datasets import DEFAULT_ROOTS, READERS
    from oval.datasets.exclusions import shipped

    for name, reader in sorted(READERS.items()):
        default = DEFAULT_ROOTS.get(name, "(none)")
        excluded = f"; {len(shipped(name))} evaluation scene patterns excluded" if shipped(name) else ""
        typer.echo(f"{name:<13}{reader.layout}\n{'':13}root: --root, ${reader.root_env}, default {default}{excluded}")


if __name__ == "__main__":
    app()
