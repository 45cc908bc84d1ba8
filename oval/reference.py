"""Reference docs generated from the pydantic models: the configuration keys and the table schemas.

`python -m oval.reference` rewrites the generated parts of `docs/configuration.md` and `docs/tables.md`
(between `<!-- generated: NAME -->` and `<!-- /generated -->`) and `docs/reference/run-directory.md`; a
test fails when any of them is stale, so the docs cannot drift from the code.
"""

from __future__ import annotations

import re
import typing
from pathlib import Path

from pydantic import BaseModel

from oval.config import ModelsConfig, RunConfig
from oval.schemas import TABLES, arrow_schema

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _field_rows(model: type[BaseModel], prefix: str = "") -> list[str]:
    """A table of `model`'s keys, nested models flattened into dotted keys."""
    rows = ["| key | default | meaning |", "|---|---|---|"]

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, info in model.model_fields.items():
            ann = info.annotation
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                walk(ann, f"{prefix}{name}.")
                continue
            default = "(required)" if info.is_required() else repr(info.get_default(call_default_factory=True))
            rows.append(f"| `{prefix}{name}` | `{default}` | {info.description} |")

    walk(model, prefix)
    return rows


def configuration_table() -> str:
    return "\n".join(_field_rows(RunConfig))


def models_reference() -> str:
    """The keys of each role in a models file (`models:`), one table per kind of entry: the roles are
    optional, so the run's table above stops at them."""
    roles: dict[type[BaseModel], list[str]] = {}
    for name, info in ModelsConfig.model_fields.items():
        kind = next(a for a in typing.get_args(info.annotation) if isinstance(a, type) and issubclass(a, BaseModel))
        roles.setdefault(kind, []).append(f"**`{name}`**: {(info.description or '').rstrip('.')}.")
    out = []
    for kind, names in roles.items():
        doc = " ".join((kind.__doc__ or "").split())  # a subclass without a docstring has pydantic's ""
        out += [" ".join(names) + (f" {doc}" if doc else ""), ""]
        out += _field_rows(kind) + [""]
    return "\n".join(out).rstrip()


def tables_reference() -> str:
    out = []
    for table, model in TABLES.items():
        out += [f"**`{table}`** ({(model.__doc__ or '').strip()})", "", "| column | type | description |"]
        out.append("|---|---|---|")
        for field in arrow_schema(model):
            kind = f"{field.type}" + (" (nullable)" if field.nullable else "")
            out.append(f"| `{field.name}` | {kind} | {model.model_fields[field.name].description} |")
        out.append("")
    return "\n".join(out).rstrip()


GENERATED = {
    "configuration.md": {"configuration": configuration_table, "models": models_reference},
    "tables.md": {"tables": tables_reference},
}
_BLOCK = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(\n<!-- /generated -->)", re.S)


def render(page: str) -> str:
    """`docs/<page>` with its generated blocks brought up to date."""
    text = (DOCS / page).read_text()
    makers = GENERATED[page]
    return _BLOCK.sub(lambda m: m[1] + makers[m[2]]() + m[4], text)


def main() -> None:
    from oval.rundir.reference import render as run_directory

    for page in GENERATED:
        (DOCS / page).write_text(render(page))
    (DOCS / "reference" / "run-directory.md").write_text(run_directory())


if __name__ == "__main__":
    main()
