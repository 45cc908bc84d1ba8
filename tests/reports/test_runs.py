"""How the commands that read a run find what they read (`oval.reports.runs`)."""

from __future__ import annotations

import json

from oval.reports.runs import refuse_container_frames


def test_a_run_that_records_no_frames_table_is_not_refused_for_lack_of_one(tmp_path):
    """A run.json another tool wrote may record annotations alone (the benchmark's paper-scale runs do): the
    container check has no frames to read there, and `oval mix` stopped on 'the run has no table frames'."""
    run = tmp_path / "run"
    run.mkdir()
    record = {"oval_version": "0", "config": {"dataset": "demo", "root": str(tmp_path)}, "shards": 0}
    (run / "run.json").write_text(json.dumps({**record, "fingerprints": {"annotations": "fp-ann"}}))
    refuse_container_frames(str(run), "a trainer")
