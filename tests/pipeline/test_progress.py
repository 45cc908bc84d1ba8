"""What a person sees while a run works: live bars on a terminal, plain lines in a log."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from tests.terminal import ANSI, Terminal


def _label_cmd(demo_root: str, run_dir) -> list[str]:
    return [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir", str(run_dir),
            "--limit", "24", "--shard-size", "4"]  # fmt: skip


def test_progress_is_drawn_live_on_a_terminal_and_advances(tmp_path):
    """Under a pseudo-terminal, frames arrive while the run works and the bars move per record: dense
    proposals on one shard of 192 images take about 16 s, so the display (redrawn every 2 s) shows the image
    count while that shard works. Shards of 48 and then 96 were each once done, in CI, before the display
    showed a count between 0 and all: its first poll waits for the progress actor to start, and a poll that
    lists the markers waits longer (4.7 s between two frames here)."""
    from oval.datasets.demo import ensure_demo_dataset

    demo_root = ensure_demo_dataset(str(tmp_path / "demo"), 192)  # eight times the shared tiny demo
    cmd = [
        *_label_cmd(demo_root, tmp_path / "run")[:-4],
        "--limit",
        "192",
        "--shard-size",
        "192",
        "--proposer",
        "dense",
    ]
    terminal = Terminal(cmd, columns=100)
    chunks: list[tuple[float, str]] = []
    for data in terminal.chunks(poll_s=0.2):
        if data:
            chunks.append((time.monotonic(), data.decode("utf-8", "replace")))
    ended = time.monotonic()
    assert terminal.returncode == 0, "".join(c for _, c in chunks)[-3000:]
    text = ANSI.sub("", "".join(c for _, c in chunks))
    assert "starting a local Ray instance" in text
    # Frames of the live table arrive while the run works, not all at once when it ends.
    summary_at = next(t for t, c in chunks if "OVAL run:" in c)
    frames = [(t, ANSI.sub("", c)) for t, c in chunks if "annotate" in ANSI.sub("", c) and t < summary_at]
    assert frames and summary_at - frames[0][0] > 1.0, "no progress before the summary"
    seen = [(int(s), int(n)) for _, c in frames for s, n in re.findall(r"propose\s+(\d)/1 images\s+(\d+)\s", c)]
    assert max(seen) == (1, 192), seen
    # Images counted while the shard is still in flight: per-record progress, not a tick per shard.
    assert any(0 < n < 192 for _, n in seen), f"the image count only moved per shard: {sorted(set(seen))}"
    assert re.search(r"judge\s+\d/1 objects\s+[\d,]+\s+[\d.,]+/s\s+failed\s+0", text), text[-2000:]
    assert re.search(r"funnel\s+192 images → [\d,]+ objects → [\d,]+ accepted, [\d,]+ rejected · 0 failed", text)
    assert ended - summary_at < 5
    assert "eta" in text
    # Nothing after the summary: Ray's colorama hook, at exit, once found the closed log behind rich's proxy.
    assert "Traceback" not in text and "Exception ignored" not in text, text[-3000:]


def test_progress_is_plain_lines_when_stderr_is_not_a_terminal(demo_root, tmp_path):
    result = subprocess.run(_label_cmd(demo_root, tmp_path / "run"), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert not ANSI.search(result.stderr), "escape codes in a log"
    lines = [line for line in result.stderr.splitlines() if line.startswith("annotate ")]
    assert lines and re.match(r"annotate\s+6/6 shards\s+\d+ obj\s+[\d.k]+/s\s+0 fail\s+\d+ s$", lines[-1]), lines
    funnel = [line for line in result.stderr.splitlines() if line.startswith("funnel ")]
    assert re.match(r"funnel\s+24 img → \d+ obj → \d+ accepted, \d+ rejected · 0 failed$", funnel[-1]), funnel


def test_plain_snapshots_thin_out_as_a_long_run_goes_on(tmp_path):
    """Every 10 s at first, then every tenth of the run's time, at most every 5 minutes: a 3-day log holds about
    900 snapshots, not 26,000."""
    progress = _bars(tmp_path, 100, 4)
    for elapsed, wait in ((0, 10), (60, 10), (100, 10), (600, 60), (2400, 240), (3000, 300), (259_200, 300)):
        progress.since = time.time() - elapsed
        assert progress._plain_interval() == pytest.approx(wait, abs=0.01), elapsed
    snapshots, elapsed = 0, 0.0
    while elapsed < 3 * 86_400:
        progress.since = time.time() - elapsed
        elapsed += progress._plain_interval()
        snapshots += 1
    assert 850 < snapshots < 950


def test_live_progress_reads_the_workers_commit_events_not_the_markers(ray_session, demo_root, tmp_path, monkeypatch):
    """While a run works, each poll reads only the commits posted since the last one (O(new events)); the
    markers are listed once before the run and once after it, however long it takes."""
    from typer.testing import CliRunner

    from oval.cli.main import app
    from oval.pipeline import progress as progress_module
    from oval.rundir.view import Markers

    refreshed, fetched = [], []
    original_refresh = Markers.refresh

    def counting_refresh(self, table):
        refreshed.append(table)
        return original_refresh(self, table)

    original_attach = progress_module.MarkerProgress.attach

    def counting_attach(self, fetch):
        def spy(cursor):
            events, nxt, working = fetch(cursor)
            fetched.extend(events)
            return events, nxt, working

        original_attach(self, spy)

    monkeypatch.setattr(Markers, "refresh", counting_refresh)
    monkeypatch.setattr(progress_module.MarkerProgress, "attach", counting_attach)
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(tmp_path / "run"), "--limit", "24"]
    result = CliRunner().invoke(app, [*args, "--shard-size", "4"])
    assert result.exit_code == 0, result.output
    tables = 6
    assert len(refreshed) == 2 * tables, len(refreshed)  # the listing before and the one after, nothing between
    # Every commit of this run reached the board: 6 shards x 6 stages, each once.
    assert sorted({(t, s) for t, s, _ in fetched}) == sorted(
        (t, s) for t in ("proposals", "objects", "descriptions", "judgments", "pools", "annotations") for s in range(6)
    )
    assert "0 failed" in result.output


TABLES = dict(
    zip(
        ("proposals", "objects", "descriptions", "judgments", "pools", "annotations"),
        ("propose", "anchor", "describe", "judge", "pools", "annotate"),
        strict=True,
    )
)


def _bars(tmp_path, width: int, shards: int):
    from rich.console import Console

    from oval.pipeline.progress import MarkerProgress
    from oval.rundir import RunStore

    console = Console(width=width, force_terminal=True, file=open(os.devnull, "w"))
    progress = MarkerProgress(RunStore.open(str(tmp_path / f"run-{width}")), TABLES, dict.fromkeys(TABLES, "fp"),
                              list(range(shards)), console, events=True)  # fmt: skip
    return progress


def _render(progress, width: int) -> str:
    from rich.console import Console, Group

    out = Console(width=width, record=True, file=open(os.devnull, "w"))
    out.print(Group(*progress.progress.get_renderables()))
    return out.export_text()


def test_a_shard_in_flight_moves_its_bar_and_its_counts(tmp_path):
    """Records done in a shard still working count in the bar (as a share of the shard) and in the totals;
    its commit replaces them with the marker's own counts, never counting them twice."""
    progress = _bars(tmp_path, 120, shards=4)
    events, working = [], [("proposals", 1, 3, 8), ("descriptions", 0, 50, 200)]
    with progress:
        progress.attach(lambda cursor: (events[cursor:], len(events), list(working)))
        events.append(("proposals", 0, {"records": 8, "images": 8, "rows": 200, "errors": 0}))
        progress.poll()
        tasks = {t.description: t for t in progress.progress.tasks}
        assert tasks["propose"].completed == pytest.approx(1 + 3 / 8)
        assert tasks["describe"].completed == pytest.approx(50 / 200)
        assert progress.records("proposals") == 11 and progress.records("descriptions") == 50
        text = _render(progress, 120)
        assert re.search(r"propose .* 1/4 images\s+11 ", text) and re.search(r"describe .* 0/4 objects\s+50 ", text)
        assert "funnel    11 images → 200 objects → 0 accepted, 0 rejected · 0 failed" in text
        working[:] = []
        events.append(("proposals", 1, {"records": 8, "images": 7, "rows": 150, "errors": 1}))
        progress.poll()
        assert progress.records("proposals") == 16 and progress.totals["proposals"]["errors"] == 1
        assert {t.description: t.completed for t in progress.progress.tasks}["propose"] == 2
        progress.detach()


def test_a_run_from_a_later_stage_starts_its_funnel_at_the_objects_it_takes_up(tmp_path):
    """A new judge config computes judge, pools and annotate again: nothing is proposed, so the funnel says how
    many objects were judged, not '0 images → 0 objects'."""
    from rich.console import Console

    from oval.pipeline.progress import MarkerProgress
    from oval.rundir import RunStore

    console = Console(width=120, force_terminal=True, file=open(os.devnull, "w"))
    tables = {t: s for t, s in TABLES.items() if s in ("judge", "pools", "annotate")}
    progress = MarkerProgress(RunStore.open(str(tmp_path / "run")), tables, dict.fromkeys(tables, "fp"), [0, 1],
                              console, events=True)  # fmt: skip
    verdicts = {"accept": 150, "reject": 63}
    events = [("judgments", 0, {"records": 214, "rows": 213, "errors": 1, **verdicts})]
    events.append(("annotations", 0, {"records": 213, "rows": 213, "errors": 0, **verdicts}))
    with progress:
        progress.attach(lambda cursor: (events[cursor:], len(events), []))
        progress.poll()
        assert progress.funnel() == "funnel    214 objects → 150 accepted, 63 rejected · 1 failed"
        progress.detach()


@pytest.mark.parametrize("width", [40, 48, 58, 66, 80, 99, 100, 119, 120, 200])
def test_the_bars_fit_the_terminal_at_paper_scale(tmp_path, width):
    """40,625 shards, 10.5M objects, rates in the thousands: every line fits its width, nothing is cut. Under
    80 columns (a split pane) the elapsed time goes first, then the ETA, then the rate; the funnel wraps."""
    progress = _bars(tmp_path, width, shards=40_625)
    events: list = []
    stats = {"records": 263, "images": 32, "rows": 263, "errors": 3, "accept": 200, "reject": 60}
    with progress:
        progress.attach(lambda cursor: (events[cursor:], len(events), [("descriptions", 39_999, 100, 263)]))
        progress.poll()
        time.sleep(0.05)
        events += [
            (t, i, {**stats, "records": 32 if t == "proposals" else 263}) for i in range(40_000) for t in TABLES
        ]
        progress.poll()
        text = _render(progress, width)
        progress.detach()
    lines = text.rstrip("\n").splitlines()
    assert len(lines) == (7 if width >= 80 else 8) and all(len(line) <= width for line in lines), text
    assert "…" not in text, text
    number = "10.5M" if width < 100 else "10,520,"  # describe also counts 100 records of a shard in flight
    assert all(number in line for line in lines[1:6]), text
    assert "fail" in lines[3] and bool(re.search(r"[\d.]+[kM]?/s", lines[3])) == (width >= 48), text
    assert ("eta" in lines[3]) == (width >= 58) and len(re.findall(r"[\d-]:[\d-]{2}:[\d-]{2}", lines[3])) == (
        2 if width >= 66 else 1 if width >= 58 else 0
    )
    funnel = " ".join(line.strip() for line in lines[6:])
    assert funnel.startswith("funnel") and re.search(r"rejected · [\d.,]+k? failed$", funnel), text


def test_compact_counts_fit_six_characters_and_round_into_the_next_unit():
    from oval.pipeline.progress import compact

    cases = {0: "0", 2142: "2,142", 99_999: "99,999", 100_000: "100k", 999_499: "999k", 999_999: "1.0M",
             10_520_000: "10.5M", 99_960_000: "100M", 1_300_000_000: "1.3G"}  # fmt: skip
    assert {n: compact(n) for n in cases} == cases


@pytest.mark.parametrize("width", [80, 120])
def test_a_mixture_counts_examples_and_draws_no_labeling_funnel(tmp_path, width):
    """`oval mix` shows one bar of examples; the funnel (images in, objects, verdicts) is a labeling run's."""
    from rich.console import Console

    from oval.pipeline.progress import MarkerProgress
    from oval.rundir import RunStore

    console = Console(width=width, force_terminal=True, file=open(os.devnull, "w"))
    store = RunStore.open(str(tmp_path / "mixture"))
    progress = MarkerProgress(store, {"examples": "mix"}, {"examples": "fp"}, [0, 1], console, events=True)
    with progress:
        progress.attach(lambda cursor: ([("examples", 0, {"rows": 1152})][cursor:], 1, []))
        progress.poll()
        text = _render(progress, width)
        progress.detach()
    assert "funnel" not in text and len(text.rstrip("\n").splitlines()) == 1, text
    assert re.search(r"mix .*1,152 ex" if width < 100 else r"mix .*1/2 examples\s+1,152 ", text), text
