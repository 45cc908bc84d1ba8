"""The tables `oval score` prints: what a person at a narrow terminal reads of them."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from oval.cli.mix import print_score

RESULT = {
    "scored": 208, "examples": 300,
    "add": {"truth": "demo: data/demo/ground_truth.parquet", "examples": 88, "r_pos": 0.449,
            "objects_per_example": 4.818, "skipped_other_dataset": 0},
    "add_pseudo": {"partial": {"targets": 297, "r_obj": 1.0}},
    "edit_remove": {"false_touch_rate": 0.0},
    "problems": {"operations ignored (malformed)": 0},
}  # fmt: skip


def _columns(text: str) -> dict[int, str]:
    """Each column's lines read in order, joined without spaces: a folded cell comes back whole."""
    cells: dict[int, list[str]] = {}
    for line in text.splitlines():
        if line.startswith("│"):
            for k, cell in enumerate(line.split("│")[1:-1]):
                cells.setdefault(k, []).append(cell.strip())
    return {k: "".join("".join(parts).split()) for k, parts in cells.items()}


@pytest.mark.parametrize("width", [40, 60, 120])
def test_every_metric_name_and_value_of_a_score_stays_whole(width):
    """Squeezed into 60 columns, one table cut `objects_per_exa…` and `data/demo/ground…`."""
    out = io.StringIO()
    print_score(RESULT, "pseudo.jsonl on mixtures/demo", Console(file=out, width=width))
    text = out.getvalue()
    assert max(len(line) for line in text.splitlines()) <= width and "…" not in text, text
    read = _columns(text)
    for metric in ("objects_per_example", "skipped_other_dataset", "false_touch_rate", "operationsignored(malformed)"):
        assert metric in read[1], (metric, read[1])
    assert "demo:data/demo/ground_truth.parquet" in read[2] and "4.818" in read[2] and "0.449" in read[2]
    assert "addvspseudo-labels(partial)" in read[0]
    assert "208 of 300 examples scored" in " ".join(text.split())
