"""The `oval` command line: thin typer commands that parse, build a config, and call the library."""

from __future__ import annotations

import os
import shutil
import sys
import textwrap

import typer

from oval.cli.apps import command_group
from oval.cli.help import name_values_by_metavar
from oval.cli.interchange import export_app, golden_import_labelstudio
from oval.cli.label import label_command, resume_command
from oval.cli.mix import mix_app, score_command
from oval.cli.models import models_app
from oval.cli.reports import golden_app, report_app
from oval.cli.status import status_command

name_values_by_metavar()
app = command_group("OVAL: open-vocabulary automatic labeling.", add_completion=False)


def _version(value: bool) -> None:
    if value:
        from oval import __version__

        typer.echo(f"oval {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """OVAL: open-vocabulary automatic labeling."""


app.command("label")(label_command)
app.command("resume")(resume_command)
app.command("status")(status_command)
app.add_typer(mix_app, name="mix")
app.command("score")(score_command)
golden_app.command("import-labelstudio")(golden_import_labelstudio)
app.add_typer(golden_app, name="golden")
app.add_typer(report_app, name="report")
app.add_typer(models_app, name="models")
app.add_typer(export_app, name="export")


@app.command("datasets")
def datasets_command() -> None:
    """List the dataset readers, the layout each expects, and where it looks for its root."""
    from oval.datasets import DEFAULT_ROOTS, READERS
    from oval.datasets.exclusions import shipped
    from oval.home import default_path

    # In a terminal, lines wrap under their text, not under the reader's name; piped, one line each.
    width = shutil.get_terminal_size().columns if sys.stdout.isatty() else None
    for name, reader in sorted(READERS.items()):
        default = default_path(DEFAULT_ROOTS[name]) if name in DEFAULT_ROOTS else "(none)"
        excluded = f"; {len(shipped(name))} evaluation scene patterns excluded" if shipped(name) else ""
        root = f"root: --root, ${reader.root_env}, default {default}{excluded}"
        for first, text in ((f"{name:<13}", reader.layout), (" " * 13, root)):
            if width is None:
                typer.echo(first + text)
            else:
                wrap = {"initial_indent": first, "subsequent_indent": " " * 13, "break_long_words": False}
                typer.echo(textwrap.fill(text, max(width, 40), break_on_hyphens=False, **wrap))


@app.command("check-models")
def check_models_command(
    config: str | None = typer.Option(
        None,
        metavar="FILE",
        help="Models config file (YAML or JSON). Default: configs/models.example.yaml (under OVAL_HOME if set).",
    ),
) -> None:
    """Validate each ONNX model's signature and ping each endpoint with a tiny request."""
    from oval.adapters.real.check import check_models
    from oval.config import ModelsConfig, load_models_config
    from oval.home import default_path, missing_default

    if config is None:
        config = default_path("configs/models.example.yaml")
        if not os.path.exists(config):
            typer.echo(f"error: {missing_default('configs/models.example.yaml', '--config FILE')}", err=True)
            raise typer.Exit(2)

    try:
        models = ModelsConfig.model_validate(load_models_config(config))
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    results = check_models(models)
    if not results:
        typer.echo(f"error: {config}: no models configured", err=True)
        raise typer.Exit(2)
    for role, ok, message in results:
        typer.echo(f"{role:<10} {'ok  ' if ok else 'FAIL'} {message.removeprefix('ok: ')}")
    if not all(ok for _, ok, _ in results):
        raise typer.Exit(1)


if __name__ == "__main__":
    app()
