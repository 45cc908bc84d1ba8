"""The worker and planner without Ray: deltas, corrupt files, failed shards, scoped recomputation."""

import os

import duckdb
import pytest

from oval.pipeline.fingerprint import stage_fingerprints
from oval.pipeline.run import plan
from oval.pipeline.state import shard_state
from oval.rundir import Markers, RunStore, marker_file, read_failure, read_marker
from oval.stages.anchor import AnchorStage

from .serial import digests, make_run, run_serial

FAULTS = {
    "fault_kinds": ["detector", "captioner", "condenser", "judge"],
    "permanent_failure_rate": 0.12,
    "transient_failure_rate": 0.3,
}
FAST = {"initial_backoff_s": 0.0}


@pytest.fixture(scope="module")
def clean(demo_root, tmp_path_factory):
    run = make_run(tmp_path_factory.mktemp("clean") / "run", demo_root)
    run_serial(run)
    return run


def _errors(run_dir) -> list[tuple]:
    return duckdb.sql(
        f"select stage, record_id, error_kind, attempts from '{run_dir}/errors/*/*.parquet' order by all"
    ).fetchall()


def test_failed_only_retry_merges_into_exactly_the_clean_result(clean, demo_root, tmp_path):
    faulty = make_run(tmp_path / "run", demo_root, fake=FAULTS, retry=FAST)
    run_serial(faulty)
    errors = _errors(faulty.run_dir)
    kinds = {e[0] for e in errors}
    assert {"propose", "describe", "judge"} <= kinds and all(e[2] == "model" and e[3] == 1 for e in errors)
    assert digests(faulty.run_dir) != digests(clean.run_dir)

    # Retrying while the server still rejects those records: the same records fail, attempts add up.
    run_serial(faulty, retry_failed=True)
    assert [(s, r, k) for s, r, k, _ in _errors(faulty.run_dir)] == [(s, r, k) for s, r, k, _ in errors]
    assert {e[3] for e in _errors(faulty.run_dir)} == {2}

    # The server is healthy again: only failed records are recomputed, merged in record order.
    healed = make_run(tmp_path / "run", demo_root, retry=FAST)
    outcomes = run_serial(healed, retry_failed=True)
    assert _errors(healed.run_dir) == []
    assert digests(healed.run_dir) == digests(clean.run_dir)  # byte for byte what a clean run writes
    actions = {(o["stage"], o["action"]) for o in outcomes}
    assert ("propose", "delta") in actions and ("describe", "delta") in actions and ("pools", "full") in actions


def test_plan_finds_truncated_and_bit_flipped_files_and_recomputes_them(clean, demo_root, tmp_path):
    run = make_run(tmp_path / "run", demo_root)
    run_serial(run)
    before = digests(run.run_dir)
    flipped = tmp_path / "run" / "objects" / "shard-00000.parquet"
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0x40  # same size: only a checksum can tell
    flipped.write_bytes(bytes(data))
    truncated = tmp_path / "run" / "judgments" / "shard-00001.parquet"
    truncated.write_bytes(truncated.read_bytes()[:100])

    store, fps = RunStore.open(run.run_dir), stage_fingerprints(run)
    anchor = AnchorStage(run)
    assert shard_state(Markers(store), anchor, 0, fps, deep=False).action == "skip"  # a size check alone misses it
    work = plan(store, run, [0, 1], fps)
    assert [c.split(":")[0] for c in work.corrupt] == ["objects/shard-00000", "judgments/shard-00001"]
    assert "sha256" in work.corrupt[0] and "truncated" in work.corrupt[1]
    assert work.states["anchor"][0].action == "full" and work.states["judge"][1].action == "full"
    assert work.states["describe"][0].action == "skip"  # upstream of the damage: untouched
    assert work.states["judge"][0].action == "blocked"  # waits for the recomputed objects
    run_serial(run)
    assert digests(run.run_dir) == before


def test_a_corrupt_input_fails_only_its_shard_and_is_recomputed_next_time(clean, demo_root, tmp_path):
    run = make_run(tmp_path / "run", demo_root)
    run_serial(run)
    before = digests(run.run_dir)
    store = RunStore.open(run.run_dir)
    proposals = tmp_path / "run" / "proposals" / "shard-00001.parquet"
    data = bytearray(proposals.read_bytes())
    data[-200] ^= 0x01
    proposals.write_bytes(bytes(data))
    os.remove(tmp_path / "run" / marker_file("objects", 1))  # make anchor read the damaged file

    outcomes = run_serial(run)  # planless: the worker itself meets the damage when it reads
    anchor = [o for o in outcomes if o["stage"] == "anchor"]
    assert [o["action"] for o in anchor] == ["skip", "failed"] and "sha256" in anchor[1]["reason"]
    assert read_failure(store, "objects", 1) is not None
    assert read_marker(store, "proposals", 1) is None  # the damaged input lost its marker
    run_serial(run)
    assert read_failure(store, "objects", 1) is None
    assert digests(run.run_dir) == before


def test_a_judge_change_recomputes_judge_pools_and_annotate_only(clean, demo_root, tmp_path):
    run = make_run(tmp_path / "run", demo_root)
    run_serial(run)
    changed = make_run(tmp_path / "run", demo_root, judge={"reasoning": "after"})
    work = plan(RunStore.open(run.run_dir), changed, [0, 1], stage_fingerprints(changed))
    actions = {stage: {s.action for s in shards.values()} for stage, shards in work.states.items()}
    assert actions == {
        "propose": {"skip"},
        "anchor": {"skip"},
        "describe": {"skip"},
        "judge": {"full"},
        "pools": {"blocked"},
        "annotate": {"blocked"},
    }
    assert work.stages_to_run == ["judge", "pools", "annotate"]


def test_a_table_never_holds_shards_of_two_configs(clean, demo_root, tmp_path):
    run = make_run(tmp_path / "run", demo_root)
    run_serial(run)
    changed = make_run(tmp_path / "run", demo_root, judge={"votes": 3})
    plan(RunStore.open(run.run_dir), changed, [0, 1], stage_fingerprints(changed))
    # Planning alone (say the recomputation is then interrupted) removes the superseded shards.
    for table in ("judgments", "pools", "annotations"):
        assert not list((tmp_path / "run" / table).glob("*shard-*")), table
    assert len(list((tmp_path / "run" / "descriptions").glob("shard-*.parquet"))) == 2


def test_each_stage_reports_every_record_once_while_its_shard_works(demo_root, tmp_path):
    """What the live bars count within a shard: propose an image at a time, describe and judge an object
    at a time (failed records included), ending at exactly the records the shard owed (its marker's
    `records`); the quick stages report only their commit."""
    run = make_run(tmp_path / "run", demo_root, fake=FAULTS, retry=FAST)
    posts: dict[tuple[str, int], list[tuple[int, int]]] = {}

    def watch(worker):
        worker.progress_every = 0.0  # every record posts, so the test sees each count
        worker.on_progress = lambda table, shard, done, total: posts.setdefault((table, shard), []).append(
            (done, total)
        )

    run_serial(run, watch=watch)
    markers = Markers(RunStore.open(run.run_dir))
    assert {t for t, _ in posts} == {"proposals", "descriptions", "judgments"}
    for (table, shard), seen in posts.items():
        stats = markers.current(table, shard, stage_fingerprints(run)[table]).stats
        owed = stats["records"]
        assert owed == (stats["images"] if table == "proposals" else stats["rows"]) + stats["errors"]
        assert {total for _, total in seen} == {owed}, (table, shard)
        dones = [done for done, _ in seen]
        assert dones == sorted(dones) and dones[-1] == owed and dones[0] < owed, (table, shard, dones)
    assert [d for d, _ in posts[("proposals", 0)]] == list(range(1, 9))  # 8 frames, one post each
    assert _errors(run.run_dir)  # faults were injected, and their records were counted too


def test_a_judge_shard_whose_every_request_went_unanswered_fails_whole_despite_its_near_duplicates(
    demo_root, tmp_path
):
    """The VLM server is down: every judge request goes unanswered. Near-duplicates are rejected without a
    request, so the shard still had rows, and it committed with every judged object a recorded failure (the
    run then ended complete). No row of it came from the judge: it is an outage, and the shard fails whole."""
    down = {"fault_kinds": ["judge"], "transient_failure_rate": 1.0, "transient_failures": 99}
    # Anchors up to 1000 apart with the same label count as near-duplicates: each image's repeated labels.
    run = make_run(
        tmp_path / "run", demo_root, fake=down, retry={**FAST, "max_attempts": 2}, judge={"dedup_distance": 1000}
    )
    outcomes = [o for o in run_serial(run) if o["stage"] == "judge"]
    assert [o["action"] for o in outcomes] == ["failed", "failed"]
    for shard, outcome in enumerate(outcomes):
        assert "EndpointDown: none of the" in outcome["reason"] and "got an answer" in outcome["reason"]
        assert read_failure(RunStore.open(run.run_dir), "judgments", shard) is not None
    assert not list((tmp_path / "run" / "judgments").glob("*.parquet"))

    # The same shards with the server up: shard 0 has near-duplicates (it committed before the fix), shard 1
    # none (it failed whole even then).
    healthy = make_run(tmp_path / "run", demo_root, retry=FAST, judge={"dedup_distance": 1000})
    run_serial(healthy)
    suppressed = [
        duckdb.sql(f"select sum(suppressed::int) from '{tmp_path}/run/judgments/shard-0000{s}.parquet'").fetchall()[0][
            0
        ]
        for s in (0, 1)
    ]
    assert suppressed[0] >= 1 and suppressed[1] == 0
