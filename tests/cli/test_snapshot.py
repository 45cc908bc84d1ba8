"""Commands over runs read one snapshot of each run: a compacted run's state is checked once per command."""

from __future__ import annotations

from collections import Counter

import pytest
from typer.testing import CliRunner

import oval.rundir.compact as compact
import oval.rundir.view as view
from oval.cli.main import app


@pytest.mark.parametrize(
    "command",
    [
        ["export", "coco", "{run}", "--out", "{tmp}/coco.json"],
        ["export", "labelstudio", "{run}", "--out", "{tmp}/ls"],
        ["mix", "{run}", "--out", "{tmp}/mix"],
        ["report", "stats", "{run}", "--out", "{tmp}/stats"],
    ],
    ids=["export coco", "export labelstudio", "mix", "report stats"],
)
def test_a_compacted_runs_state_is_checked_once_per_command(demo_run, tmp_path, monkeypatch, command):
    """The state check stats every marker and shard file (1.6 s at the paper's 40,625 shards). The exports
    and `oval mix` opened each run anew for the completeness check, each table and the container check:
    three to four checks per command."""
    checks: Counter[str] = Counter()
    state = compact.run_state

    def counted(store, *args, **kwargs):
        checks[store.root] += 1
        return state(store, *args, **kwargs)

    monkeypatch.setattr(compact, "run_state", counted)
    monkeypatch.setattr(view, "run_state", counted)
    args = [part.format(run=demo_run, tmp=tmp_path) for part in command]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert list(checks.values()) == [1], checks
