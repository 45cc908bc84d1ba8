"""Arrow schemas derived from pydantic models: the pydantic model is the single definition of a table."""

from __future__ import annotations

import types
import typing
from typing import Any, Literal, get_args, get_origin

import pyarrow as pa
from pydantic import BaseModel

_SCALARS: dict[type, pa.DataType] = {
    str: pa.string(),
    int: pa.int64(),
    float: pa.float64(),
    bool: pa.bool_(),
    bytes: pa.binary(),
}


def _arrow_type(annotation: Any) -> tuple[pa.DataType, bool]:
    """Map a Python annotation to (Arrow type, nullable)."""
    origin = get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"only Optional[X] unions are supported, got {annotation}")
        arrow_type, _ = _arrow_type(args[0])
        return arrow_type, True
    if origin is Literal:
        return pa.string(), False
    if origin is list:
        (item,) = get_args(annotation)
        item_type, _ = _arrow_type(item)
        return pa.list_(item_type), False
    if annotation in _SCALARS:
        return _SCALARS[annotation], False
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):  # nested rows become structs
        return pa.struct(list(arrow_schema(annotation))), False
    raise TypeError(f"no Arrow mapping for {annotation!r}")


def arrow_schema(model: type[BaseModel]) -> pa.Schema:
    """The Arrow schema of a table row model; field descriptions become field metadata."""
    fields = []
    for name, info in model.model_fields.items():
        arrow_type, nullable = _arrow_type(info.annotation)
        metadata = {"description": info.description} if info.description else None
        fields.append(pa.field(name, arrow_type, nullable=nullable, metadata=metadata))
    return pa.schema(fields)


class RowError(ValueError):
    """A row that does not fit its table's model: an unknown or missing column, or a value not allowed."""


def _literals(model: type[BaseModel]) -> dict[str, set[Any]]:
    """The allowed values of each Literal column (Optional[Literal] too, where None is also allowed)."""
    allowed = {}
    for name, info in model.model_fields.items():
        annotation, extra = info.annotation, set()
        if get_origin(annotation) in (typing.Union, types.UnionType):
            extra = {None}
            annotation = next(a for a in get_args(annotation) if a is not type(None))
        if get_origin(annotation) is Literal:
            allowed[name] = set(get_args(annotation)) | extra
    return allowed


def to_table(model: type[BaseModel], rows: list[dict[str, Any]]) -> pa.Table:
    """Build a table with exactly the model's schema (columns in model order, types enforced).

    A key the model does not have, a required column that is missing, or a Literal column's value outside its
    choices raises `RowError` naming the row and the column, instead of vanishing or being stored."""
    schema = arrow_schema(model)
    names = set(schema.names)
    required = {n for n, info in model.model_fields.items() if info.is_required()}
    for i, row in enumerate(rows):
        keys = row.keys()
        if keys - names:
            raise RowError(f"{model.__name__} row {i}: unknown column(s) {sorted(keys - names)}")
        if required - keys:
            raise RowError(f"{model.__name__} row {i}: missing column(s) {sorted(required - keys)}")
    columns = {name: [row.get(name) for row in rows] for name in schema.names}
    for name, allowed in _literals(model).items():
        bad = next((v for v in columns[name] if v not in allowed), _NONE)
        if bad is not _NONE:
            i = columns[name].index(bad)
            choices = ", ".join(sorted(map(repr, allowed - {None})))
            raise RowError(f"{model.__name__} row {i}: {name}={bad!r} is not one of {choices}")
    return pa.Table.from_pydict(columns, schema=schema)


_NONE = object()
