"""Compacted report tables: exactly the shards' rows, read by reports only while the run is unchanged."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from oval.cli.reports import checked
from oval.pipeline.fingerprint import stage_fingerprints
from oval.pipeline.run import write_run_file
from oval.reports import runs
from oval.reports.runs import incomplete, one_snapshot, table_files
from oval.reports.stats import stats_report
from oval.rundir import RunDir, RunStore, data_file, failure_file, marker_file, record_failure
from oval.rundir.compact import compact, read_compaction
from oval.rundir.layout import COMPACTED_FILE, compacted_file

from ..pipeline.serial import make_run, run_serial
from .helpers import recommit


@pytest.fixture
def run_dir(demo_root, tmp_path) -> Path:
    run = make_run(tmp_path / "run", demo_root, limit=24, shard_size=4)
    run_serial(run)
    write_run_file(RunStore.open(run.run_dir), run, stage_fingerprints(run), list(range(6)))
    _compact(tmp_path / "run", rows_per_file=50)  # ~6 objects per image: several parts, cut between shards
    return tmp_path / "run"


def _compact(run_dir: Path, rows_per_file: int = 2_000_000):
    rd = RunDir.open(str(run_dir))
    chosen = {t: [rd.current(t, s) for s in rd.shard_ids] for t in ("frames", "annotations")}
    return compact(rd.store, rd.tables, chosen, rows_per_file=rows_per_file)


def _files(run_dir: Path, table: str) -> list[str]:
    runs._CACHES.clear()
    with one_snapshot():
        return [os.path.relpath(f, run_dir) for f in table_files(str(run_dir), table)]


def _stats(run_dir: Path) -> dict:
    runs._CACHES.clear()
    with one_snapshot():
        return stats_report([str(run_dir)])


def test_the_compacted_tables_are_the_shards_rows_in_shard_order_and_reports_read_them(run_dir):
    record = read_compaction(RunStore.open(str(run_dir)))
    assert record is not None and record.shards == 6
    for table in ("frames", "annotations"):
        shards = pa.concat_tables(pq.read_table(run_dir / data_file(table, s)) for s in range(6))
        compacted = pa.concat_tables(pq.read_table(run_dir / rel) for rel in record.tables[table])
        assert compacted.equals(shards)
        assert _files(run_dir, table) == record.tables[table]
    parts = record.tables["annotations"]
    assert len(parts) > 1 and parts[0] == compacted_file("annotations", 0)
    assert all(record.files[rel].rows >= 50 for rel in parts[:-1])

    compacted_stats = _stats(run_dir)
    (run_dir / COMPACTED_FILE).unlink()
    assert _files(run_dir, "annotations") == [data_file("annotations", s) for s in range(6)]
    assert _stats(run_dir) == compacted_stats


def test_a_failure_record_a_new_run_json_or_a_new_commit_makes_the_compaction_stale(run_dir):
    compacted = [compacted_file("annotations", 0)]
    shards = [data_file("annotations", s) for s in range(6)]
    assert _files(run_dir, "annotations")[:1] == compacted

    record_failure(RunStore.open(str(run_dir)), "pools", 3, "f" * 16, "boom")
    assert _files(run_dir, "annotations") == shards
    os.remove(run_dir / failure_file("pools", 3))
    assert _files(run_dir, "annotations")[:1] == compacted  # the listing is the recorded one again

    original = (run_dir / "run.json").read_bytes()
    (run_dir / "run.json").write_text(json.dumps(json.loads(original), indent=2))  # other bytes, same values
    assert _files(run_dir, "annotations") == shards
    (run_dir / "run.json").write_bytes(original)
    assert _files(run_dir, "annotations")[:1] == compacted  # run.json counts by its bytes, not its mtime

    # A judge shard recommitted with one verdict flipped: what was built on it is stale, and reports say so.
    flip = {"accept": "reject", "reject": "accept"}
    recommit(run_dir, "judgments", 2, lambda rows: [{**rows[0], "verdict": flip[rows[0]["verdict"]]}, *rows[1:]])
    assert _files(run_dir, "annotations") == [s for s in shards if s != data_file("annotations", 2)]
    stale = "5/6 (1 stale (inputs changed))"
    assert incomplete([str(run_dir)]) == [f"{run_dir}: pools {stale}; annotations {stale}"]


def test_a_shard_file_rewritten_in_place_behind_its_marker_makes_the_compaction_stale(run_dir):
    """The run's state holds each listed file's size and mtime: a report table's shard rewritten in place, which
    leaves its folder's own mtime as it was, makes the reports read the shards again, as they would have."""
    compacted = [compacted_file("annotations", 0)]
    shard = run_dir / data_file("annotations", 1)
    folder_mtime, before = shard.parent.stat().st_mtime_ns, shard.stat()
    data = shard.read_bytes()
    with open(shard, "r+b") as f:  # the same bytes, written again where they are
        f.write(data)
    os.utime(shard, ns=(before.st_atime_ns, before.st_mtime_ns + 1_000))  # a later mtime, whatever the clock
    assert shard.parent.stat().st_mtime_ns == folder_mtime
    assert _files(run_dir, "annotations") == [data_file("annotations", s) for s in range(6)]
    os.utime(shard, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert _files(run_dir, "annotations")[:1] == compacted  # the recorded state again


def test_a_corrupt_compacted_file_is_not_read_and_the_shards_give_the_same_report(run_dir):
    before = _stats(run_dir)
    part = run_dir / compacted_file("annotations", 0)
    data = part.read_bytes()
    stat = part.stat()
    part.write_bytes(data[:100] + bytes([data[100] ^ 1]) + data[101:])  # same size, one bit
    os.utime(part, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1))
    assert _files(run_dir, "annotations")[:1] == [data_file("annotations", 0)]
    assert _stats(run_dir) == before
    assert incomplete([str(run_dir)]) == []  # the run itself is complete: only its compaction is not usable


def test_a_run_cut_to_fewer_parts_leaves_no_old_part_behind(run_dir):
    before = sorted(p.name for p in (run_dir / "_compacted" / "annotations").iterdir())
    record = _compact(run_dir)  # one large part now
    after = sorted(p.name for p in (run_dir / "_compacted" / "annotations").iterdir())
    assert len(before) > 1 and after == ["part-00000.parquet"] == [Path(r).name for r in record.tables["annotations"]]


def test_oval_label_ends_by_compacting_the_run_it_completed(demo_run):
    record = read_compaction(RunStore.open(str(demo_run)))
    assert record is not None and record.shards == 3  # 24 images in shards of 8
    assert _files(demo_run, "annotations") == record.tables["annotations"] == [compacted_file("annotations", 0)]
    assert _files(demo_run, "frames") == [compacted_file("frames", 0)]


@pytest.fixture
def small_groups(run_dir, monkeypatch) -> Path:
    """The run compacted again with row groups of 7 rows, so ranges cross row groups as well as parts."""
    from oval.rundir import compact as compact_module

    monkeypatch.setattr(compact_module, "ROW_GROUP", 7)
    _compact(run_dir, rows_per_file=50)
    return run_dir


def test_any_range_of_compacted_rows_is_those_rows_of_the_shards_in_order(small_groups):
    from oval.rundir.compact import read_compacted_rows, row_group_starts

    store = RunStore.open(str(small_groups))
    record = read_compaction(store)
    shards = [pq.read_table(small_groups / data_file("annotations", s)) for s in range(6)]
    assert record.shard_rows["annotations"] == [t.num_rows for t in shards]
    assert record.shard_rows["frames"] == [4] * 6
    every = pa.concat_tables(shards)
    total = every.num_rows
    parts = [record.files[rel].rows for rel in record.tables["annotations"]]
    starts = row_group_starts(store, record, "annotations")
    assert len(parts) > 1 and starts[0] == 0 and len(starts) > len(parts) and starts == sorted(set(starts))
    assert parts[0] in starts  # the second part's first row group starts where the first part ends
    columns = ["object_id", "label", "verdict"]
    for lo, hi in [
        (0, total),
        (0, 1),
        (5, 9),
        (6, 40),
        (parts[0] - 3, parts[0] + 11),
        (parts[0], parts[0]),
        (total - 1, total),
        (total, total),
        (3, 3),
    ]:
        got = read_compacted_rows(store, record, "annotations", lo, hi, columns + ["not_a_column"])
        assert got.equals(every.select(columns).slice(lo, hi - lo)), (lo, hi)


def test_a_range_past_the_end_or_a_part_of_other_rows_is_an_error_naming_the_file(small_groups):
    from oval.rundir.commit import ShardCorrupt
    from oval.rundir.compact import read_compacted_rows

    store = RunStore.open(str(small_groups))
    record = read_compaction(store)
    total = sum(record.shard_rows["annotations"])
    with pytest.raises(ShardCorrupt, match=f"annotations has {total} rows, not rows 0-{total + 1}"):
        read_compacted_rows(store, record, "annotations", 0, total + 1)
    part = small_groups / record.tables["annotations"][0]
    pq.write_table(pq.read_table(part).slice(1), part)
    with pytest.raises(ShardCorrupt, match=f"{part}: .* rows, the compaction says"):
        read_compacted_rows(store, record, "annotations", 0, 5)


def test_a_flipped_bit_in_a_compacted_page_fails_the_read_never_gives_other_rows(small_groups):
    """The mixture reads row ranges of compacted files without hashing the whole file (the driver checked its
    sha256 once); each page it reads is checked against its CRC, and a page whose header no longer decodes
    fails too: either is `ShardCorrupt` naming the file, never other rows."""
    from oval.rundir.commit import ShardCorrupt
    from oval.rundir.compact import read_compacted_rows

    store = RunStore.open(str(small_groups))
    record = read_compaction(store)
    part = small_groups / record.tables["annotations"][0]
    good = part.read_bytes()
    rows = record.files[record.tables["annotations"][0]].rows
    expected = read_compacted_rows(store, record, "annotations", 0, rows)
    chunk = pq.ParquetFile(part).metadata.row_group(0).column(1)  # object_id of the first row group
    failed = 0
    for offset in range(chunk.data_page_offset + 20, chunk.data_page_offset + chunk.total_compressed_size, 7):
        data = bytearray(good)
        data[offset] ^= 0x10
        part.write_bytes(bytes(data))
        try:
            assert read_compacted_rows(store, record, "annotations", 0, rows).equals(expected)
        except ShardCorrupt as exc:
            assert str(exc).startswith(f"{part}: {part.relative_to(small_groups)} does not match its sha256")
            failed += 1
    assert failed > 0


@pytest.mark.parametrize("key", ["shard_rows", "error_rows"])
def test_a_finished_run_whose_compaction_predates_a_key_is_compacted_again(key, demo_run, demo_root, tmp_path):
    """`oval mix` reads a compacted run's rows by shard only with the record's `shard_rows`, and the reports
    count failed images from its `error_rows`; a record written before either was kept is otherwise current,
    so the next `oval label` of the finished run writes it again."""
    import shutil

    from typer.testing import CliRunner

    from oval.cli.main import app

    copy = tmp_path / "run"
    shutil.copytree(demo_run, copy)
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(copy), "--shard-size", "8"]
    assert CliRunner().invoke(app, args).exit_code == 0  # the copy's compaction is current now, whatever the copy did
    assert "compacted" not in CliRunner().invoke(app, args).output
    record = json.loads((copy / COMPACTED_FILE).read_text())
    del record[key]
    (copy / COMPACTED_FILE).write_text(json.dumps(record))
    store = RunStore.open(str(copy))
    assert not getattr(read_compaction(store), key)
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "compacted frames (24 rows), annotations (164 rows)" in result.output
    rd = RunDir.open(str(copy))
    record = read_compaction(store)
    assert record.shard_rows["annotations"] == [rd.current("annotations", s).rows for s in range(3)]
    # Every table's error rows, from its markers' file entries (the demo's images all decode: no failed image).
    errors = {t: sum(e.rows for s in range(3) for r, e in rd.current(t, s).files.items() if r.startswith("errors/"))
              for t in rd.tables}  # fmt: skip
    assert record.error_rows == errors and set(errors) == set(rd.tables) and errors["proposals"] == 0
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0 and "compacted" not in again.output  # current now: not made a third time


def _beside(ask) -> tuple[object, list[object]]:
    """`ask()` made as `oval report` makes a report (`cli.reports.checked`): what it gave, and each attempt's."""
    attempts = []

    def make():
        attempts.append(ask())
        return attempts[-1]

    runs._CACHES.clear()
    with one_snapshot():
        return checked(make), attempts


def test_a_report_is_read_from_the_compaction_while_its_state_check_runs_beside_it(run_dir):
    def files():
        return [os.path.relpath(f, run_dir) for f in table_files(str(run_dir), "annotations")]

    compacted = read_compaction(RunStore.open(str(run_dir))).tables["annotations"]
    assert _beside(files) == (compacted, [compacted])  # the check confirmed it: one attempt

    # Changed since the compaction: the first attempt read the compacted files before the check said so, and
    # what it gave was dropped; the second read the shards, as a report made without the check beside does.
    record_failure(RunStore.open(str(run_dir)), "pools", 3, "f" * 16, "boom")
    shards = [data_file("annotations", s) for s in range(6)]
    assert _beside(files) == (shards, [compacted, shards])


def test_a_run_found_changed_beside_the_completeness_check_is_named_as_incomplete(run_dir, tmp_path):
    """The completeness check itself is made again: a stale compaction taken as complete on the first attempt
    must not hide the shards its run has lost since; and a line about another run waits for the checks."""
    import shutil

    partial = tmp_path / "partial"
    shutil.copytree(run_dir, partial)
    (partial / COMPACTED_FILE).unlink()
    os.remove(partial / marker_file("annotations", 5))
    flip = {"accept": "reject", "reject": "accept"}
    recommit(run_dir, "judgments", 2, lambda rows: [{**rows[0], "verdict": flip[rows[0]["verdict"]]}, *rows[1:]])

    stale = "5/6 (1 stale (inputs changed))"
    lines, attempts = _beside(lambda: incomplete([str(run_dir), str(partial)]))
    assert lines == [
        f"{run_dir}: pools {stale}; annotations {stale}",
        f"{partial}: annotations 5/6 (1 not committed)",
    ]
    assert len(attempts) == 1  # the first attempt raised StaleCompaction (runs.incomplete) before it gave lines
    runs._CACHES.clear()
    with one_snapshot(), runs.checks_beside(), pytest.raises(runs.StaleCompaction):
        incomplete([str(run_dir), str(partial)])
