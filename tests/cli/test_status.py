"""The table `oval status` prints: what a person at a narrow terminal reads of it."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from oval.cli.status import print_status
from oval.pipeline.status import RunStatus, StageStatus

STAGES = ["propose", "anchor", "describe", "judge", "pools", "annotate"]


def _status() -> RunStatus:
    stages = [StageStatus(name, shards=40_625, done=40_611, failed=3, pending=11, rows=10_684_334) for name in STAGES]
    stages[3] = StageStatus(
        "judge", shards=40_625, done=40_600, failed=3, pending=22, rows=10_680_112,
        records_failed={"EndpointDown": 1_204, "unparseable": 17},
        pending_reasons={"not committed": 14, "stale (inputs changed)": 8},
    )  # fmt: skip
    return RunStatus("runs/scannet-sparse", "scannet", "sparse", 40_625, stages, failed_shards=[], corrupt=[])


@pytest.mark.parametrize("width", [40, 60, 80])
def test_stage_names_and_counts_stay_whole_at_a_narrow_terminal(width):
    out = io.StringIO()
    print_status(_status(), Console(file=out, width=width))
    text = out.getvalue()
    assert max(len(line) for line in text.splitlines()) <= width
    assert "…" not in text
    rows: list[list[str]] = []  # a cell rich wrapped continues on lines whose stage cell is empty
    for line in text.splitlines():
        if line.startswith("│"):
            cells = [c.strip() for c in line.split("│")[1:-1]]
            if cells[0]:
                rows.append(cells)
            else:
                rows[-1] = [f"{a} {b}".strip() for a, b in zip(rows[-1], cells, strict=True)]
    # Every block starts with the stage, whole; every count and text of the run appears whole in some block.
    assert {row[0] for row in rows} == set(STAGES)
    judge = [c for row in rows if row[0] == "judge" for c in row[1:]]
    for cell in ("40600/40625", "3", "22", "10680112", "EndpointDown: 1204, unparseable: 17",
                 "not committed (14), stale (inputs changed) (8)"):  # fmt: skip
        assert cell in judge, (cell, judge)
