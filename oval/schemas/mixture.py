"""Rows of a mixture's structured copy: one per training example, with what scoring needs to know."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from oval.schemas.tables import _Row  # one row base for every table: frozen, unknown keys refused


class ContextEntry(_Row):
    """One entry of the map shown to the model, and the truth about it."""

    id: int = Field(description="The entry's id in the serialized map (1-based, after sorting).")
    label: str = Field(description="Label as shown (possibly corrupted).")
    description: str = Field(description="Short description as shown.")
    x: int = Field(description="Point x as shown, 0-1000.")
    y: int = Field(description="Point y as shown, 0-1000.")
    action: Literal["keep", "edit", "remove"] = Field(description="What a perfect model does with it.")
    corruption: Literal["none", "label", "position", "far", "duplicate", "hallucination"] = Field(
        description="How it was corrupted."
    )
    clean_label: str = Field(description="The label it should have (for edits).")
    clean_x: int = Field(description="Where it should be, x (for edits).")
    clean_y: int = Field(description="Where it should be, y (for edits).")
    displacement: float = Field(description="Distance between shown and clean point, in 0-1000 units.")
    synonyms: list[str] = Field(description="Labels that also count as correct for it.")
    pair: int | None = Field(default=None, description="For a duplicate: the id of the entry it duplicates.")


class Operation(_Row):
    """One operation of a target: add, edit or remove."""

    op: Literal["add", "edit", "remove"] = Field(description="The operation.")
    id: int | None = Field(default=None, description="Entry id (edit, remove).")
    label: str | None = Field(default=None, description="Label (add, or an edit of the label).")
    description: str | None = Field(default=None, description="Short description (add).")
    x: int | None = Field(default=None, description="Point x (add, or an edit of the position).")
    y: int | None = Field(default=None, description="Point y (add, or an edit of the position).")


class TruthObject(_Row):
    """An accepted object of the image: what ADD is scored against."""

    label: str = Field(description="Accepted label.")
    x: int = Field(description="Anchor x, 0-1000.")
    y: int = Field(description="Anchor y, 0-1000.")
    box_x0: int = Field(description="Box left, 0-1000.")
    box_y0: int = Field(description="Box top, 0-1000.")
    box_x1: int = Field(description="Box right, 0-1000.")
    box_y1: int = Field(description="Box bottom, 0-1000.")
    synonyms: list[str] = Field(description="Labels that also count as correct.")
    in_context: bool = Field(description="Given in the context (so it must not be added again).")


class ExampleRow(_Row):
    """One training example of a mixture."""

    example_id: str = Field(description="Stable id: hash of mixture seed, proposer, image id and repeat.")
    dataset: str = Field(description="Dataset of the image.")
    run: str = Field(description="Run directory the objects came from.")
    image_id: str = Field(description="Image id in that run.")
    image_path: str = Field(
        description="Image path relative to the manifest's image_root (a full path or URI when the mixture was "
        "built with --absolute-paths)."
    )
    task: Literal["add", "edit_remove"] = Field(description="Task family.")
    subtask: str = Field(description="add: empty, crop, subsample; edit_remove: noop, edit, remove, mixed.")
    q: float | None = Field(default=None, description="Per-object corruption probability of the example.")
    forced: bool = Field(description="No object drew a corruption, so one was corrupted to keep the sub-task.")
    drawn: int = Field(description="Objects that drew a corruption with probability q (before forcing).")
    context: list[ContextEntry] = Field(description="The map shown to the model, in serialized order.")
    target: list[Operation] = Field(description="The operations a perfect model answers.")
    truth: list[TruthObject] = Field(description="The image's accepted objects (ADD scoring).")
    prompt: str = Field(description="The user turn as serialized.")
    answer: str = Field(description="The assistant turn as serialized.")
