"""What a person sees while a run works: live bars on a terminal, plain lines in a log."""

from __future__ import annotations

import os
import pty
import re
import select
import subprocess
import sys
import time

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _label_cmd(demo_root: str, run_dir) -> list[str]:
    return [sys.executable, "-m", "oval.cli.main", "label", "demo", "--root", demo_root, "--run-dir", str(run_dir),
            "--limit", "24", "--shard-size", "4"]  # fmt: skip


def test_progress_is_drawn_live_on_a_terminal_and_advances(demo_root, tmp_path):
    controller, terminal = pty.openpty()
    env = {**os.environ, "COLUMNS": "100", "LINES": "40", "TERM": "xterm-256color"}
    proc = subprocess.Popen(
        _label_cmd(demo_root, tmp_path / "run"), stdin=terminal, stdout=terminal, stderr=terminal, env=env
    )
    os.close(terminal)
    chunks: list[tuple[float, str]] = []
    while True:
        ready, _, _ = select.select([controller], [], [], 0.2)
        if ready:
            try:
                data = os.read(controller, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append((time.monotonic(), data.decode("utf-8", "replace")))
        elif proc.poll() is not None:
            break
    ended = time.monotonic()
    proc.wait()
    os.close(controller)
    assert proc.returncode == 0, "".join(c for _, c in chunks)[-3000:]
    text = ANSI.sub("", "".join(c for _, c in chunks))
    assert "starting a local Ray instance" in text
    # Frames of the live table arrive while the run works, not all at once when it ends.
    summary_at = next(t for t, c in chunks if "OVAL run:" in c)
    frames = [(t, ANSI.sub("", c)) for t, c in chunks if "annotate" in ANSI.sub("", c) and t < summary_at]
    assert frames and summary_at - frames[0][0] > 1.0, "no progress before the summary"
    counts = {int(m) for _, c in frames for m in re.findall(r"propose\s.*?(\d+)/6", c)}
    assert len(counts) >= 2 and max(counts) == 6, f"propose never advanced: {sorted(counts)}"
    assert ended - summary_at < 5
    assert "eta" in text


def test_progress_is_plain_lines_when_stderr_is_not_a_terminal(demo_root, tmp_path):
    result = subprocess.run(_label_cmd(demo_root, tmp_path / "run"), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert not ANSI.search(result.stderr), "escape codes in a log"
    lines = [line for line in result.stderr.splitlines() if line.startswith("annotate ")]
    assert lines and re.match(r"annotate\s+6/6 shards\s+\d+ rows\s+0 fail\s+\d+ acc\s+\d+ rej", lines[-1]), lines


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
            events, nxt = fetch(cursor)
            fetched.extend(events)
            return events, nxt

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
