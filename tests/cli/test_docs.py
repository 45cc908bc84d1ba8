"""Everything a user sees is documented: every command has help, every config field a description."""

from pydantic import BaseModel
from typer.testing import CliRunner

from oval.cli.main import app
from oval.config import RunConfig

runner = CliRunner()


def _models(model: type[BaseModel]) -> list[type[BaseModel]]:
    found = [model]
    for info in model.model_fields.values():
        if isinstance(info.annotation, type) and issubclass(info.annotation, BaseModel):
            found += _models(info.annotation)
    return found


def _commands():
    """(path, click command) of every command and subcommand of `oval`, however deep."""
    import typer.main

    def walk(command, path: list[str]):
        yield path, command
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk(sub, [*path, name])

    yield from walk(typer.main.get_command(app), [])


def test_every_config_field_has_a_description():
    missing = [
        f"{m.__name__}.{name}"
        for m in _models(RunConfig)
        for name, info in m.model_fields.items()
        if not info.description
    ]
    assert missing == []


def test_configs_are_frozen_and_forbid_unknown_keys():
    for model in _models(RunConfig):
        assert model.model_config.get("frozen") and model.model_config.get("extra") == "forbid", model.__name__


def test_every_command_has_help():
    """Every command and subcommand, however deep, has help text, and `--help` prints its own usage (so
    `oval mix stats --help` is about `mix stats`, not `mix`)."""
    seen = []
    for path, command in _commands():
        if not path:
            continue
        assert command.help, path
        result = runner.invoke(app, [*path, "--help"], prog_name="oval", terminal_width=200)
        assert result.exit_code == 0 and f"Usage: oval {' '.join(path)} " in result.output, (path, result.output)
        seen.append(" ".join(path))
    assert {"mix stats", "mix build", "models export yoloe", "models export sam", "report golden"} <= set(seen)


def _panel_entries(text: str, title: str) -> list[list[str]]:
    """The rows of a help panel as [first line, continuation lines...], each the text inside the box."""
    entries: list[list[str]] = []
    inside = False
    for line in text.splitlines():
        if line.startswith("╭─ "):
            inside = line.startswith(f"╭─ {title} ")
        elif line.startswith("╰"):
            inside = False
        elif inside and line.startswith("│"):
            row = line[1:-1]
            if row[:2].strip():
                entries.append([row])
            elif entries:
                entries[-1].append(row)
    return entries


def test_help_at_80_columns_cuts_nothing_and_breaks_no_summary_early():
    """At 80 columns no help shortens a word with `…`, and a group's list of commands wraps each summary as
    the width allows: a line breaks only where the next word would not fit (typer's rich help had kept the
    docstrings' line breaks there)."""
    cut, early, entries = [], [], 0
    for path, _ in _commands():
        text = runner.invoke(app, [*path, "--help"], prog_name="oval", env={"COLUMNS": "80"}).output
        cut += [f"{' '.join(path)}: {line.strip()}" for line in text.splitlines() if "…" in line]
        for entry in _panel_entries(text, "Commands"):
            entries += 1
            start = len(entry[0]) - len(entry[0][2:].lstrip().split("  ", 1)[-1].lstrip()) if len(entry) > 1 else 0
            width = len(entry[0]) - start - 1
            lines = [row[start:].rstrip() for row in entry]
            for this, following in zip(lines, lines[1:], strict=False):
                if len(this) + 1 + len(following.split()[0]) <= width:
                    early.append(f"{' '.join(path) or 'oval'}: {this!r} then {following!r}")
    assert cut == []
    assert early == []
    assert entries >= 25  # the check saw the groups' lists


def test_help_names_every_value_by_what_it_is_not_by_its_python_type():
    """Usage lines name arguments in capitals, in click's notation (RUN..., DATASET, [GOLDEN]), and no
    argument, option or flag shows a Python type (`<str>`, `<list[str]>`, `<bool>`): arguments are named by
    their metavar, options that take a value show one (DIR, FILE, N, ...), flags take none."""
    import re

    bad, arguments = [], 0
    for path, command in _commands():
        if getattr(command, "commands", None):
            continue
        text = runner.invoke(app, [*path, "--help"], prog_name="oval", terminal_width=200).output
        usage = next(line for line in text.splitlines() if "Usage:" in line)
        bad += [f"{' '.join(path)}: usage {m}" for m in re.findall(r"\{[^}]*\}", usage)]
        bad += [
            f"{' '.join(path)}: {m}"
            for m in re.findall(r"<(?:str|int|float|bool|path|file|list\[[^>]*\]|[a-z]+ range)>", text)
        ]
        arguments += text.count("─ Arguments ─")
    assert bad == []
    assert arguments >= 10  # the check saw the argument panels

    label = runner.invoke(app, ["export", "coco", "--help"], prog_name="oval", terminal_width=120).output
    assert "Usage: oval export coco [OPTIONS] RUN..." in label
    assert re.search(r"--masks\s+--no-masks\s+Add each object", label), label


def test_the_docs_document_every_column_and_config_key():
    from pathlib import Path

    from oval.schemas import TABLES, arrow_schema

    docs = Path(__file__).parents[2] / "docs"
    tables, configuration = (docs / "tables.md").read_text(), (docs / "configuration.md").read_text()
    missing = [f"{t}.{f.name}" for t, m in TABLES.items() for f in arrow_schema(m) if f"| `{f.name}` |" not in tables]
    assert missing == []
    for model in _models(RunConfig):
        for name, info in model.model_fields.items():
            if not (isinstance(info.annotation, type) and issubclass(info.annotation, BaseModel)):
                assert f"{name}` |" in configuration, f"{model.__name__}.{name}"


def test_links_in_the_readme_and_docs_point_inside_the_repository():
    import re
    from pathlib import Path

    root = Path(__file__).parents[2]
    assert len((root / "README.md").read_bytes()) <= 12_000, "the README is the front door: keep it at 12 KB"
    broken = []
    for page in [root / "README.md", *sorted((root / "docs").rglob("*.md"))]:
        text = page.read_text()
        for machine_path in ("../shared", "/work/", "/tmp/", "/root/"):
            assert machine_path not in text, (page, machine_path)
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
            if "://" not in target and not (page.parent / target).exists():
                broken.append(f"{page.relative_to(root)} -> {target}")
    assert broken == []


def test_version_is_printed():
    from oval import __version__

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output == f"oval {__version__}\n"


def test_options_that_set_a_config_key_share_its_description():
    """One wording per setting: `oval label --limit` says what `limit` says in the configuration reference."""
    import typer.main

    from oval.config import MixConfig

    group = typer.main.get_command(app)
    checked = 0
    for command, model in ((group.commands["label"], RunConfig), (group.commands["mix"].commands["build"], MixConfig)):
        for param in command.params:
            field = model.model_fields.get(param.name)
            if field is not None and param.name not in {"dataset", "models"}:
                assert param.help.startswith(field.description), (command.name, param.name)
                checked += 1
    assert checked >= 11
