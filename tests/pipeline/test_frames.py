"""The driver's frame commit (`oval.pipeline.frames.commit_frames`): after a kill, and when the listing changed."""

from __future__ import annotations

import io
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from rich.console import Console

from oval.config import RunConfig
from oval.datasets.listing import frame_table
from oval.pipeline.fingerprint import fingerprint_parts, fingerprints_of, stage_fingerprints
from oval.pipeline.frames import TABLES, commit_frames
from oval.pipeline.run import label, write_run_file
from oval.pipeline.summary import RunSummary
from oval.rundir import RunConflict, RunStore, data_file, marker_file

from .serial import digests, make_run, run_serial


def _keep_only_frames_shard(run_dir: Path, keep: int) -> None:
    """What a kill right after the first frame commit leaves when the pool's first commit was not shard 0."""
    for path in (run_dir / "_commits").rglob("*.json"):
        if path.relative_to(run_dir).as_posix() != marker_file("frames", keep):
            path.unlink()
    for path in run_dir.rglob("*.parquet"):
        if path.relative_to(run_dir).as_posix() != data_file("frames", keep):
            path.unlink()


def test_a_rerun_after_only_a_middle_frame_shard_committed_is_the_uninterrupted_run(demo_root, tmp_path):
    reference = make_run(tmp_path / "reference", demo_root, shard_size=4)
    run_serial(reference)
    killed = make_run(tmp_path / "killed", demo_root, shard_size=4)
    store = RunStore.open(killed.run_dir)
    fingerprint = stage_fingerprints(killed)["frames"]
    assert commit_frames(store, killed, frame_table(killed), fingerprint).shards == [0, 1, 2, 3]
    _keep_only_frames_shard(tmp_path / "killed", keep=2)

    run_serial(killed)  # failed with "array_take has no kernel matching (string, null)" on the empty shards
    assert digests(tmp_path / "killed") == digests(tmp_path / "reference")


def test_a_hole_no_new_frame_fills_is_skipped_and_cleared(demo_root, tmp_path):
    run = make_run(tmp_path / "run", demo_root, shard_size=4)
    store = RunStore.open(run.run_dir)
    fingerprint = stage_fingerprints(run)["frames"]
    frames = frame_table(run)
    commit_frames(store, run, frames, fingerprint)
    _keep_only_frames_shard(tmp_path / "run", keep=2)
    (tmp_path / "run" / data_file("frames", 1)).write_bytes(b"left by a killed writer")

    # The listing shrank to shard 2's frames and two more: they fill hole 0; hole 1 stays empty.
    kept = frames.slice(8, 6)
    assert commit_frames(store, run, kept, fingerprint).shards == [0, 2]
    committed = sorted(p.relative_to(tmp_path / "run").as_posix() for p in (tmp_path / "run").rglob("*.parquet"))
    assert committed == [data_file("frames", 0), data_file("frames", 2)]
    ids = frames.column("image_id").to_pylist()
    assert pq.read_table(tmp_path / "run" / data_file("frames", 0)).column("image_id").to_pylist() == ids[12:14]
    assert pq.read_table(tmp_path / "run" / data_file("frames", 2)).column("image_id").to_pylist() == ids[8:12]


def _done(run_dir: Path, root: str, **overrides) -> RunConfig:
    """A complete run of 16 demo frames in shards of 8, computed without Ray, with its run.json."""
    run = make_run(run_dir, root, **overrides)
    run_serial(run)
    parts = fingerprint_parts(run)
    write_run_file(RunStore.open(run.run_dir), run, fingerprints_of(parts), [0, 1], parts)
    return run


def _files(run_dir: Path) -> dict[str, bytes]:
    """Every file of a run but the lock's: its empty lock file and the fencing epoch, which every driver that
    takes the lock moves on (a plan's too)."""
    files = {p.relative_to(run_dir).as_posix(): p.read_bytes() for p in sorted(run_dir.rglob("*")) if p.is_file()}
    return {k: v for k, v in files.items() if k not in (".lock", "_commits/epoch.json")}


def _plan(run_dir: Path, root: str, **overrides) -> RunSummary:
    return label(make_run(run_dir, root, **overrides), Console(file=io.StringIO()), plan_only=True)


def test_a_plan_under_a_new_shard_size_replaces_nothing_and_says_what_a_run_would(demo_root, tmp_path):
    """Before, `--plan --shard-size 4` committed the new frame shards and so deleted every shard of every
    table computed from the old ones."""
    _done(tmp_path / "run", demo_root)
    before = _files(tmp_path / "run")
    summary = _plan(tmp_path / "run", demo_root, shard_size=4)
    assert summary.superseded == [
        "frames: 2 shards replaced (shard_size: 8 -> 4), with the 12 shards computed from them"
    ]
    assert (summary.images, summary.shards) == (16, 4)
    assert all(reasons == {"frames replaced": 2, "not computed yet": 2} for reasons in summary.planned.values())
    assert _files(tmp_path / "run") == before  # no new frame shard beside the old ones, run.json as it was


def test_a_plan_over_fewer_frames_deletes_nothing_and_counts_the_shards_a_run_deletes(demo_root, tmp_path):
    _done(tmp_path / "run", demo_root)
    before = _files(tmp_path / "run")
    summary = _plan(tmp_path / "run", demo_root, limit=8)
    line = "frames: 1 shard no longer used (this listing fills fewer shards), with the 6 shards computed from them"
    assert summary.superseded == [line]
    assert (summary.images, summary.shards) == (8, 1)
    assert all(reasons == {} for reasons in summary.planned.values())
    assert _files(tmp_path / "run") == before


def test_a_plan_with_a_scene_excluded_names_the_images_gone_and_new(demo_root, tmp_path):
    run = _done(tmp_path / "run", demo_root)
    scenes = frame_table(run).column("scene").to_pylist()
    assert scenes == ["scene000"] * 10 + ["scene001"] * 6
    (tmp_path / "exclude.txt").write_text("scene000\n")
    before = _files(tmp_path / "run")
    summary = _plan(tmp_path / "run", demo_root, exclude=[str(tmp_path / "exclude.txt")])
    # Shard 0 loses its 8 frames and takes the 8 new ones (scene001's last 4, scene002's 4); shard 1 keeps
    # scene001's first 6 and loses scene000's last 2.
    line = (
        "frames: 2 shards replaced (10 images no longer listed, 10 of them now excluded, and 8 new), with the 12 "
        "shards computed from them"
    )
    assert summary.superseded == [line]
    assert (summary.images, summary.shards) == (14, 2)
    assert all(reasons == {"frames replaced": 2} for reasons in summary.planned.values())
    assert _files(tmp_path / "run") == before


def test_a_run_under_a_new_shard_size_replaces_the_frame_shards_and_drops_what_was_computed_from_them(
    demo_root, tmp_path
):
    run = _done(tmp_path / "run", demo_root)
    smaller = make_run(tmp_path / "run", demo_root, shard_size=4)
    fps = stage_fingerprints(smaller)
    store = RunStore.open(smaller.run_dir)
    result = commit_frames(store, smaller, frame_table(smaller), fps["frames"])
    assert result.shards == [0, 1, 2, 3]
    assert dict(result.replaced) == {stage_fingerprints(run)["frames"]: 2} and result.dropped == 12
    assert sorted(p.name for p in (tmp_path / "run" / "_commits").rglob("shard-*.json")) == [
        f"shard-0000{i}.json" for i in range(4)
    ]  # the four new frame shards, and no shard of another table
    again = commit_frames(store, smaller, frame_table(smaller), fps["frames"])
    assert not again.replaced and not again.unlisted and again.dropped == 0


def test_a_run_whose_images_are_no_longer_listed_under_the_same_config_stops_before_deleting_anything(
    demo_root, tmp_path
):
    """A scene folder gone from the dataset (a disk not mounted, a folder being copied) under the same config:
    before, the run replaced both frame shards and deleted the 12 shards computed from them. Now it stops
    with one error naming what it would lose and the way on; the plan says so; --dataset-changed goes on."""
    import shutil

    root = tmp_path / "demo"
    shutil.copytree(demo_root, root)
    run = _done(tmp_path / "run", str(root))
    before = _files(tmp_path / "run")
    shutil.move(root / "images" / "scene000", tmp_path / "scene000")
    with pytest.raises(RunConflict) as refused:
        label(run, Console(file=io.StringIO()))
    lost = (
        "10 images of this run are no longer listed under the config that listed them, and 12 shards were computed "
        "from them"
    )
    assert str(refused.value) == (
        f"{run.run_dir}: {lost}; this run stopped before deleting any. If part of the dataset cannot be reached now "
        "(a disk not mounted, a folder being copied), fix that and run again; if those images are gone for good, "
        "run again with --dataset-changed (--plan shows what it replaces)"
    )
    assert _files(tmp_path / "run") == before
    assert label(run, Console(file=io.StringIO()), plan_only=True).stops == lost
    assert label(run, Console(file=io.StringIO()), plan_only=True, dataset_changed=True).stops == ""
    shutil.move(tmp_path / "scene000", root / "images" / "scene000")  # the disk is back: nothing to do
    summary = label(run, Console(file=io.StringIO()))
    assert summary.complete and summary.shards_run == 0 and not summary.superseded
    assert _files(tmp_path / "run").keys() >= before.keys()


def test_a_changed_listing_config_deletes_what_it_no_longer_lists_without_asking(demo_root, tmp_path):
    """A shorter --limit or a new exclusion is the user's own change: the plan names what a run deletes and
    says nothing of stopping."""
    _done(tmp_path / "run", demo_root)
    assert _plan(tmp_path / "run", demo_root, limit=8).stops == ""
    (tmp_path / "exclude.txt").write_text("scene000\n")
    assert _plan(tmp_path / "run", demo_root, exclude=[str(tmp_path / "exclude.txt")]).stops == ""


def test_an_exclusion_list_that_grew_under_the_same_config_is_no_reason_to_stop(demo_root, tmp_path):
    """The user's exclusion file (or the list OVAL ships, or one in the dataset root) names a scene more: its
    images are to go, so a run deletes what was computed from them without asking, as it does for images
    whose exclusion is new to the config."""
    exclude = tmp_path / "exclude.txt"
    exclude.write_text("scene999\n")
    _done(tmp_path / "run", demo_root, exclude=[str(exclude)])
    exclude.write_text("scene999\nscene000\n")
    summary = _plan(tmp_path / "run", demo_root, exclude=[str(exclude)])
    assert summary.stops == ""
    assert summary.superseded == [
        "frames: 2 shards replaced (10 images no longer listed, 10 of them now excluded, and 8 new), with the 12 "
        "shards computed from them"
    ]


def test_a_damaged_frame_shard_the_listing_rebuilds_byte_for_byte_is_written_again_and_keeps_its_work(
    demo_root, tmp_path
):
    """Before, a frame shard whose file was truncated or lost (a bad copy, a disk error) was replaced, and the
    six shards computed from it deleted and computed again, though the listing gives the same frames. Now
    the plan says so and deletes nothing; the run writes the file again and keeps the six."""
    run = _done(tmp_path / "run", demo_root)
    before = _files(tmp_path / "run")
    shard = tmp_path / "run" / data_file("frames", 1)
    shard.write_bytes(before[data_file("frames", 1)][:100])  # truncated
    damaged = _files(tmp_path / "run")
    problem = f"{data_file('frames', 1)} has 100 bytes, its marker says {len(before[data_file('frames', 1)])} "
    problem += "(truncated or rewritten)"
    summary = label(run, Console(file=io.StringIO()), plan_only=True)
    kept = "byte for byte what its marker records, so the 6 shards computed from it stay"
    assert summary.repaired == [f"{problem}: a run writes it again from the listing, {kept}"]
    assert summary.superseded == [] and all(reasons == {} for reasons in summary.planned.values())
    assert _files(tmp_path / "run") == damaged  # a plan writes nothing

    summary = label(run, Console(file=io.StringIO()))
    assert summary.repaired == [f"{problem}: written again from the listing, {kept}"]  # printed and in --json
    assert summary.complete and summary.shards_run == 0 and summary.superseded == []
    after = _files(tmp_path / "run")
    assert after[data_file("frames", 1)] == before[data_file("frames", 1)]
    # Every file of the six stage tables (data, errors, markers) is as it was: not one was computed again.
    stage_files = [k for k in before if {*k.split("/")[:2]} & {*TABLES, "errors"}]
    assert len(stage_files) == 6 * 2 * 3
    assert {k: after[k] for k in stage_files} == {k: before[k] for k in stage_files}


def test_a_damaged_frame_shard_whose_images_changed_size_is_replaced_with_what_was_computed_from_it(
    demo_root, tmp_path
):
    """The listing's frame rows carry each image's size: when the rebuilt shard is not the bytes the stage
    shards were computed from, it is replaced as before, and they go."""
    import shutil

    import cv2

    root = tmp_path / "demo"
    shutil.copytree(demo_root, root)
    _done(tmp_path / "run", str(root))
    frame = pq.read_table(tmp_path / "run" / data_file("frames", 1)).to_pylist()[0]
    image = root / frame["image_path"]
    cv2.imwrite(str(image), cv2.resize(cv2.imread(str(image)), (frame["width"] // 2, frame["height"] // 2)))
    (tmp_path / "run" / data_file("frames", 1)).unlink()
    summary = _plan(tmp_path / "run", str(root))
    assert summary.repaired == []
    line = (
        "frames: 1 shard replaced (1 whose files no longer match their markers), with the 6 shards computed from them"
    )
    assert summary.superseded == [line]
