"""Rendering `bench/results.json`: `bench/results.md`, the generated table of `docs/benchmark.md` and the
README's benchmark line. Every figure a reader sees comes from the one JSON file the benchmark wrote, and
`tests/bench/test_report.py` fails when a committed rendering is stale."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

HERE = Path(__file__).parent
RESULTS = HERE / "results.json"
DOC = HERE.parent / "docs" / "benchmark.md"
README = HERE.parent / "README.md"
# The paper's scale (appendix "Training mixture, per dataset"): 1.3 M images, 10.7 M sparse and 41.6 M dense objects.
PAPER_IMAGES = 1_300_000
PAPER_OBJECTS = {"sparse": 10_700_000, "dense": 41_600_000}
_BLOCK = re.compile(r"(<!-- generated: bench/results.json -->\n)(.*?)(<!-- /generated -->)", re.S)


def load(path: Path = RESULTS) -> dict[str, Any]:
    return json.loads(path.read_text())


def tables(results: dict[str, Any]) -> list[str]:
    """The targets table and, where the overhead part ran, the projection to the paper's scale."""
    lines = ["| target | measured | goal | met | detail |", "|---|---:|---|---|---|"]
    lines += [
        f"| {r['target']} | {r['measured']} | {r['goal']} | {'yes' if r['met'] else 'no'} | {r['detail']} |"
        for r in results["results"]
    ]
    lines += projection_lines(results.get("projection") or [])
    return lines


def projection_key(p: dict[str, Any]) -> tuple[str, str]:
    """(frame size, proposer) of a projection row; rows written before both were recorded are 640x480 sparse."""
    return p.get("frame", "640x480"), p.get("proposer", "sparse")


def projection_lines(projection: list[dict[str, Any]]) -> list[str]:
    """Per stage, OVAL's own CPU per unit and in CPU-hours at the paper's scale, for every (frame size,
    proposer) measured; then what one core of describe and of judge workers can feed a model server."""
    if not projection:
        return []
    columns = sorted(
        {projection_key(p) for p in projection}, key=lambda k: (k[0] != "640x480", k[0], k[1] != "sparse")
    )
    by = {(p["stage"], *projection_key(p)): p for p in projection}
    stages = list(dict.fromkeys(p["stage"] for p in projection))

    def hours(stage: str, key: tuple[str, str]) -> float | None:
        p = by.get((stage, *key))
        if p is None:
            return None
        units = PAPER_IMAGES if p["unit"] == "image" else PAPER_OBJECTS[key[1]]
        return p["cpu_ms_per_unit"] / 1000 * units / 3600

    names = [f"{frame} {proposer}" for frame, proposer in columns]
    lines = [
        "",
        f"Projection to the paper's {PAPER_IMAGES / 1e6:.1f} M images ({PAPER_OBJECTS['sparse'] / 1e6:.1f} M sparse, "
        f"{PAPER_OBJECTS['dense'] / 1e6:.1f} M dense objects): OVAL's own CPU per stage, from the worker CPU of "
        "zero-cost runs (instant fakes that still build every model request as the real adapters do: DAM's PNG "
        "per object, the judge's JPEG per image); the model servers' own time comes on top.",
        "",
        "| stage | unit | "
        + " | ".join(f"CPU ms, {n}" for n in names)
        + " | "
        + " | ".join(f"CPU-hours, {n}" for n in names)
        + " | model calls |",
        "|---|---|" + "---:|" * (2 * len(columns)) + "---|",
    ]
    for stage in stages:
        first = [p for p in projection if p["stage"] == stage][-1]  # the latest wording of its model calls
        ms = [by.get((stage, *k), {}).get("cpu_ms_per_unit") for k in columns]
        hs = [hours(stage, k) for k in columns]
        lines.append(
            f"| {stage} | {first['unit']} | "
            + " | ".join("n/a" if v is None else f"{v:g}" for v in ms)
            + " | "
            + " | ".join("n/a" if h is None else f"{h:,.1f}" for h in hs)
            + f" | {first['model_calls']} |"
        )
    totals = [sum(h for s in stages if (h := hours(s, k)) is not None) for k in columns]
    lines.append("| all | | " + " | " * (len(columns) - 1) + " | " + " | ".join(f"{t:,.0f}" for t in totals) + " | |")
    feeds = []
    for frame, proposer in columns:
        rates = [
            f"{stage} {1000 / p['cpu_ms_per_unit']:.1f}"
            for stage in ("describe", "judge")
            if (p := by.get((stage, frame, proposer))) and p["cpu_ms_per_unit"] > 0
        ]
        if rates:
            feeds.append(f"{frame} {proposer}: {', '.join(rates)}")
    if feeds:
        lines += [
            "",
            "Requests per second one core of workers prepares (describe: one DAM request per object, plus its "
            "condense; judge: per object): " + "; ".join(feeds) + ". A model server that answers R requests per "
            "second is kept busy by R divided by that many cores of that stage's workers.",
        ]
    return lines


def results_md(results: dict[str, Any]) -> str:
    head = f"# OVAL benchmark ({results['date']}, {results['machine']}, Python {results['python']})"
    return "\n".join([head, "", *tables(results)]) + "\n"


def _short(target: str) -> str:
    """A target's name without its details; one that starts with a command in backticks is that command."""
    if target.startswith("`"):
        return target[: target.index("`", 1) + 1]
    return re.split(r" \(| on the |, ", target)[0]


def summary_line(results: dict[str, Any]) -> str:
    """One sentence for the README: how many targets were met, and which were not."""
    targets = [r for r in results["results"] if not r["goal"].startswith("cost")]
    missed = [_short(r["target"]) for r in targets if not r["met"]]
    met = len(targets) - len(missed)
    cores = results["machine"].split(", ")[1]  # "x86_64, 2 cores, Linux ...": the number that matters
    line = f"`make bench` ({results['date']}, {cores}): {met} of {len(targets)} targets met"
    return line + (f"; not met: {'; '.join(dict.fromkeys(missed))}." if missed else ".")


def with_block(text: str, body: str, where: Path) -> str:
    if not _BLOCK.search(text):
        raise ValueError(f"{where}: no <!-- generated: bench/results.json --> block")
    return _BLOCK.sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


def doc_text(results: dict[str, Any], current: str) -> str:
    return with_block(current, "\n".join(tables(results)) + "\n", DOC)


def readme_text(results: dict[str, Any], current: str) -> str:
    return with_block(current, summary_line(results) + "\n", README)


def write_all(results: dict[str, Any]) -> None:
    (HERE / "results.md").write_text(results_md(results))
    DOC.write_text(doc_text(results, DOC.read_text()))
    README.write_text(readme_text(results, README.read_text()))


if __name__ == "__main__":  # re-render the committed files from results.json
    write_all(load())
