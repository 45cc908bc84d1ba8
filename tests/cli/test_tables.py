"""What a person sees of a command's tables and lists: as wide as their terminal, every number whole."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys

from rich.console import Console

from oval.cli.tables import print_blocks
from tests.terminal import run_in_terminal

METRICS = [f"metric_{k}" for k in range(10)]


def _printed(width: int) -> str:
    out = io.StringIO()
    rows = [
        [f"slice {s}", *(f"0.{s}{k}{k}\n[0.{s}{k}0, 0.{s}{k}9]" for k in range(9)), "10,700,000"] for s in range(3)
    ]
    print_blocks(Console(file=out, width=width), "Judge vs. human golden labels", [("slice", "left")],
                 [(m, "right") for m in METRICS], rows)  # fmt: skip
    return out.getvalue()


def test_a_table_wider_than_the_console_is_split_into_blocks_that_fit_with_every_number_whole():
    text = _printed(80)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "…" not in text
    # Each block repeats the key column; the metrics come in their order, each once.
    headers = [line for line in lines if line.startswith("┃")]
    assert len(headers) > 1 and all(h.split("┃")[1].strip() == "slice" for h in headers)
    assert re.findall(r"metric_\d", "".join(headers)) == METRICS
    for s in range(3):
        for k in range(9):
            assert f"0.{s}{k}{k}" in text and f"[0.{s}{k}0, 0.{s}{k}9]" in text
        assert text.count(f"slice {s}") == len(headers)
    assert text.count("10,700,000") == 3
    assert lines[0] == "Judge vs. human golden labels"


def test_a_table_that_fits_is_one_table_under_its_title():
    text = _printed(400)
    assert len([line for line in text.splitlines() if line.startswith("┃")]) == 1
    assert text.splitlines()[0].strip() == "Judge vs. human golden labels"


def _in_terminal(args: list[str], columns: int) -> str:
    """`oval ARGS` under a pseudo-terminal `columns` wide: what the person at it reads."""
    terminal = run_in_terminal([sys.executable, "-m", "oval.cli.main", *args], columns)
    assert terminal.returncode == 0, terminal.text()[-3000:]
    return terminal.text()


def test_reports_fit_an_80_column_terminal_with_every_count_and_metric_whole(demo_run, golden, tmp_path):
    """Both commands printed on a console 200 columns wide whatever the terminal: in an 80-column one every
    line was broken in two by the terminal, box drawing and all."""
    stats = _in_terminal(["report", "stats", str(demo_run), "--out", str(tmp_path)], 80)
    report = json.loads((tmp_path / "stats.json").read_text())
    (row,) = report["rows"]
    lines = [line for line in stats.splitlines() if not line.startswith("wrote ")]  # a path: the terminal wraps it
    assert max(len(line) for line in lines) <= 80, stats
    assert "…" not in stats
    for count in ("frames", "accepted", "rejected", "total"):
        (line,) = [line for line in lines if line.strip().startswith(count.replace("_", " ") + " ")]
        assert line.split()[-1] == f"{row[count]}", line
    assert "top rejection reasons, demo sparse" in stats
    for reason in row["top_rejection_reasons"]:  # whole sentences, folded to the width at most
        assert reason["reason"].split()[-1] in stats

    text = _in_terminal(["report", "golden", str(demo_run), "--golden", str(golden), "--out", str(tmp_path)], 80)
    golden_json = json.loads((tmp_path / "golden.json").read_text())
    assert max(len(line) for line in text.splitlines() if not line.startswith("wrote ")) <= 80, text
    assert "…" not in text
    overall = golden_json["overall"]
    for metric in ("agreement", "kappa", "balanced_accuracy", "coverage"):  # the overall row's values, whole
        low, high = overall["ci"][metric]
        assert f"{overall[metric]:.3f}" in text and f"[{low:.3f}, {high:.3f}]" in text, metric


def test_the_dataset_list_wraps_under_its_text_in_a_terminal_and_is_one_line_each_piped():
    from oval.datasets import READERS

    text = _in_terminal(["datasets"], 80)
    lines = text.splitlines()
    # Longer only where one path has no space to break at (nuScenes' list of JSON tables).
    assert all(len(line) <= 80 or len(line[13:].split()) == 1 for line in lines), text
    assert [line.split()[0] for line in lines if not line.startswith(" ")] == sorted(READERS)
    piped = subprocess.run([sys.executable, "-m", "oval.cli.main", "datasets"], capture_output=True, text=True)
    assert piped.returncode == 0 and len(piped.stdout.splitlines()) == 2 * len(READERS)
    assert " ".join(text.split()) == " ".join(piped.stdout.split())  # the same words, only wrapped


def test_a_block_that_does_not_fit_even_alone_wraps_its_keys_and_numbers_instead_of_cutting_them():
    """`oval mix stats` names its rows in sentences ("per-object corruption rate (after forcing)"): at 60
    columns the key and one number do not fit side by side, and rich cut both with `…`."""
    keys = ["per-object corruption rate (after forcing)", "displacement: jitter / edit / remove"]
    rows = [[keys[0], "0.298", "0.250"], [keys[1], "<= 10 / 15-100 / >= 300", "3-9 / - / 360-360"]]
    for width in (40, 60):
        out = io.StringIO()
        print_blocks(Console(file=out, width=width), "Mixture", [("quantity", "left")],
                     [("configured", "right"), ("realised", "right")], rows)  # fmt: skip
        text = out.getvalue()
        assert max(len(line) for line in text.splitlines()) <= width and "…" not in text
        # Each column's lines read in order, block after block: a wrapped cell comes back whole, in its row.
        columns: dict[int, list[str]] = {}
        for line in text.splitlines():
            if line.startswith("│"):
                for k, cell in enumerate(line.split("│")[1:-1]):
                    columns.setdefault(k, []).append(cell.strip())
        read = {k: " ".join(" ".join(cells).split()) for k, cells in columns.items()}
        assert " ".join(keys) in read[0]
        assert "0.298 <= 10 / 15-100 / >= 300" in read[1]
        assert "0.250 3-9 / - / 360-360" in read[1] + " " + read.get(2, "")
