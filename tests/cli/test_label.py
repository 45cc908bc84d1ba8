"""The summary `oval label` prints: what a person at a narrow terminal reads of it."""

from __future__ import annotations

import io

from rich.console import Console

from oval.cli.label import print_summary
from oval.pipeline.summary import RunSummary

RUN_DIR = "runs/scannet-sparse-2026-12-25-judge-qwen3-vl-32b"


def _value_column(text: str) -> str:
    """The table's second column, its cells' lines joined (stripped): what rich folded comes back whole."""
    cells = [line.split("│")[2] for line in text.splitlines() if line.count("│") == 3]
    return "".join(cell.strip() for cell in cells)


def test_the_summary_folds_paths_at_a_narrow_terminal_instead_of_cutting_them():
    summary = RunSummary(
        run_dir=RUN_DIR, images=24, images_labeled=24, objects=164, accept=119, reject=45, skip=0, failed_images=0,
        failed_shards=["judge shard-00003: EndpointDown: the judge at http://127.0.0.1:8003/v1 answered none"],
    )  # fmt: skip
    out = io.StringIO()
    print_summary(summary, Console(file=out, width=40))
    text = out.getvalue()
    assert max(len(line) for line in text.splitlines()) <= 40
    assert "…" not in text
    values = _value_column(text)  # lines broken at spaces lose them: compare without whitespace
    assert f"{RUN_DIR}/annotations/*.parquet" in values
    assert "".join(summary.failed_shards[0].split()) in "".join(values.split())
