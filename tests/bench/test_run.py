"""How `python bench/run.py PART...` merges what its parts return into results.json."""

from bench.parts import PARTS
from bench.results import PartResults
from bench.run import merge


def _row(part: str, target: str, measured: float) -> dict:
    return {"part": part, "target": target, "measured": measured, "goal": "g", "met": True, "detail": "d"}


def _projection(frame: str, proposer: str, stage: str, ms: float) -> dict:
    return {"stage": stage, "frame": frame, "proposer": proposer, "cpu_ms_per_unit": ms}


def test_a_part_run_again_replaces_all_its_rows_and_keeps_the_others_in_part_order():
    previous = {
        "results": [_row("mix", "old mix target", 1.0), _row("memory", "peak", 1.07), _row("mix", "e2e", 701.0)],
        "projection": [
            _projection("640x480", "sparse", "describe", 31.5),
            _projection("1296x968", "dense", "describe", 102.5),
        ],
    }
    mix = PartResults("mix")
    mix.record("e2e", 1800.0, ">= 10000", False, "measured again")
    overhead = PartResults("overhead")
    overhead.projection.append(_projection("640x480", "sparse", "describe", 20.0))
    merged = merge(previous, [mix, overhead], {"date": "2026-12-18"})
    assert [(r["part"], r["target"], r["measured"]) for r in merged["results"]] == [
        ("memory", "peak", 1.07),
        ("mix", "e2e", 1800.0),  # the renamed old target is gone with the part's other rows
    ]
    assert merged["projection"] == [
        _projection("1296x968", "dense", "describe", 102.5),
        _projection("640x480", "sparse", "describe", 20.0),
    ]
    assert merged["date"] == "2026-12-18"


def test_every_part_is_a_function_returning_its_results():
    assert list(PARTS)[:3] == ["memory", "saturation", "mix"] and len(PARTS) == 14
    assert all(callable(run) and run.__annotations__["return"] == "PartResults" for run in PARTS.values())
