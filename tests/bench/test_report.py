"""The benchmark's renderings (bench/results.md, docs/benchmark.md's table, the README's line) are
bench/results.json's figures, never copied by hand."""

from __future__ import annotations

from bench.report import DOC, HERE, README, doc_text, load, readme_text, results_md, summary_line


def test_every_committed_rendering_is_the_committed_results_json():
    results = load()
    assert (HERE / "results.md").read_text() == results_md(results), "stale: run `python -m bench.report`"
    assert DOC.read_text() == doc_text(results, DOC.read_text()), "stale: run `python -m bench.report`"
    assert README.read_text() == readme_text(results, README.read_text()), "stale: run `python -m bench.report`"


def test_the_readme_line_counts_targets_not_costs_and_names_each_missed_one():
    row = {"measured": 1, "detail": "d"}
    results = {
        "date": "2026-12-17",
        "machine": "x86_64, 2 cores, Linux 6",
        "results": [
            {**row, "target": "report stats on the paper's 10.7 M objects (seconds)", "goal": "< 5", "met": False},
            {**row, "target": "server saturation at 1x (achieved / max)", "goal": ">= 0.9", "met": True},
            {**row, "target": "describe request, 640x480: OpenCV / PIL", "goal": "cost, no target", "met": True},
            {**row, "target": "mixtures: `oval mix` end to end, per CPU-second", "goal": ">= 10000", "met": False},
            {**row, "target": "`oval report golden (4,000 objects)` on the paper's", "goal": "< 5", "met": False},
        ],
    }
    assert summary_line(results) == (
        "`make bench` (2026-12-17, 2 cores): 1 of 4 targets met; "
        "not met: report stats; mixtures: `oval mix` end to end; `oval report golden (4,000 objects)`."
    )
    block = "a\n<!-- generated: bench/results.json -->\nold\n<!-- /generated -->\nb\n"
    assert readme_text(results, block) == block.replace("old\n", summary_line(results) + "\n")


def test_the_projection_scales_each_measured_cost_to_the_paper_s_images_and_objects():
    from bench.report import projection_lines

    def row(stage, unit, ms, **where):
        return {"stage": stage, "unit": unit, "cpu_ms_per_unit": ms, "model_calls": "c", **where}

    projection = [
        row("propose", "image", 10.0),  # written before frame sizes were recorded: 640x480 sparse
        row("describe", "object", 20.0),
        row("propose", "image", 40.0, frame="1296x968", proposer="dense"),
        row("describe", "object", 100.0, frame="1296x968", proposer="dense"),
    ]
    lines = projection_lines(projection)
    header = next(line for line in lines if line.startswith("| stage"))
    assert "CPU ms, 640x480 sparse | CPU ms, 1296x968 dense" in header
    describe = next(line for line in lines if line.startswith("| describe"))
    # 10.7 M sparse objects x 20 ms = 59.4 CPU-hours; 41.6 M dense objects x 100 ms = 1,155.6 CPU-hours
    assert "| 20 | 100 | 59.4 | 1,155.6 |" in describe
    total = next(line for line in lines if line.startswith("| all"))
    assert total.endswith("| 63 | 1,170 | |")  # + 1.3 M images x 10 ms = 3.6 h and x 40 ms = 14.4 h
    assert "640x480 sparse: describe 50.0; 1296x968 dense: describe 10.0" in lines[-1]
