"""The summary `oval label` prints: what a person at a narrow terminal reads of it."""

from __future__ import annotations

import io

import pytest
import typer
from rich.console import Console

from oval.cli.label import finish, print_summary
from oval.config import RunConfig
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


def test_only_the_stages_over_max_failed_fraction_are_reported_and_they_make_the_exit_1(capsys):
    """Each stage's failures against the records it was given: judge 9 of 101 is over 5% and is reported;
    describe 3 of 118, and pools at exactly 5%, are not (the rule is 'more than')."""
    run = RunConfig(dataset="demo", root="data/demo", run_dir=RUN_DIR)
    summary = RunSummary(
        run_dir=RUN_DIR, images=24, images_labeled=24, objects=101, accept=70, reject=31, skip=0, failed_images=0,
        failed_records={"describe": {"model": 3}, "judge": {"model": 9}, "pools": {"model": 5}},
        records={"propose": 24, "anchor": 118, "describe": 118, "judge": 101, "pools": 100, "annotate": 92},
    )  # fmt: skip
    with pytest.raises(typer.Exit) as stopped:
        finish(summary, run, quiet=True)
    assert stopped.value.exit_code == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"judge: 9 of 101 objects failed (8.9%, more than max_failed_fraction 5%); see {RUN_DIR}/errors/"]
    under = RunSummary(**{**summary.__dict__, "failed_records": {"describe": {"model": 3}, "pools": {"model": 5}}})
    finish(under, run, quiet=True)  # no exit: every stage at or under its share
    assert capsys.readouterr().err == ""
