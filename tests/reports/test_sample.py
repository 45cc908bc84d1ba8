"""Sampling whole images in SQL: the counts, the seeded order and the rows fetched, against plain Python."""

from collections import Counter

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from oval.ids import stable_hash
from oval.reports.sample import frame_locations, has_column, images_per_count, objects_per_image, ranked, rows_of


@pytest.fixture
def shards(tmp_path):
    """Three annotation files with images spread over them, in a file order that is not sorted."""
    rows = [
        {"object_id": f"o{k:03d}", "image_id": f"i{(k * 7) % 11:02d}", "dataset": "ab"[k % 2], "n": k}
        for k in range(60)
    ]
    files = []
    for part, name in enumerate(["c.parquet", "a.parquet", "b.parquet"]):
        path = tmp_path / name
        pq.write_table(pa.Table.from_pylist(rows[part * 20 : (part + 1) * 20]), path)
        files.append(str(path))
    return files, rows


def test_objects_per_image_and_images_per_count(shards):
    files, rows = shards
    per_image = objects_per_image(duckdb.connect(), files)
    counts = Counter(r["image_id"] for r in rows)
    assert dict(zip(*(per_image.column(c).to_pylist() for c in ("image_id", "objects")), strict=True)) == counts
    bins = images_per_count(per_image, without_objects=4)
    assert bins[0] == 4 and sum(bins) == len(counts) + 4
    assert all(bins[n] == sum(c == n for c in counts.values()) for n in range(1, len(bins)))
    empty = objects_per_image(duckdb.connect(), files).slice(0, 0)
    assert images_per_count(empty) == [0] and images_per_count(empty, 3) == [3]


def test_ranked_is_the_seeded_order_of_every_image():
    ids = [f"img{i}" for i in range(500)]
    assert ranked(ids, "view", 3, 24) == sorted(ids, key=lambda i: stable_hash("view", 3, i))[:24]
    assert ranked(ids, "view", 3, 24) != ranked(ids, "view", 4, 24)
    assert ranked(ids, "golden", 0, 1000) == sorted(ids, key=lambda i: stable_hash("golden", 0, i))


def test_rows_of_fetches_only_the_chosen_images_in_file_order_or_sorted(shards):
    files, rows = shards
    con = duckdb.connect()
    chosen = ["i03", "i08", "i00"]
    got = rows_of(con, files, ["object_id", "image_id", "n"], chosen)
    assert [r["n"] for r in got] == [r["n"] for r in rows if r["image_id"] in chosen]  # the files' own order
    by_object = rows_of(con, files, ["object_id", "image_id"], chosen, order="image_id, object_id DESC")
    assert [(r["image_id"], r["object_id"]) for r in by_object] == sorted(
        ((r["image_id"], r["object_id"]) for r in rows if r["image_id"] in chosen),
        key=lambda t: (t[0], -int(t[1][1:])),
    )
    assert rows_of(con, files, ["object_id"], []) == []


def test_rows_of_keeps_the_files_order_where_the_engine_would_not(tmp_path):
    # DuckDB keeps a scan's order by default, so a small input cannot tell whether rows_of asks for it. With
    # many row groups read by four threads and insertion order not preserved, a filtered scan comes back
    # out of order; rows_of must still give the files' order (the order golden markers are numbered in).
    rows = [{"object_id": f"o{k:05d}", "image_id": f"i{k % 50:02d}", "n": k} for k in range(40_000)]
    files = []
    for part, name in enumerate("dcab"):
        path = tmp_path / f"{name}.parquet"
        pq.write_table(pa.Table.from_pylist(rows[part * 10_000 : (part + 1) * 10_000]), path, row_group_size=500)
        files.append(str(path))
    con = duckdb.connect()
    con.execute("SET threads = 4")
    con.execute("SET preserve_insertion_order = false")
    chosen = [f"i{k:02d}" for k in range(0, 50, 2)]
    got = rows_of(con, files, ["n"], chosen)
    assert [r["n"] for r in got] == [r["n"] for r in rows if r["image_id"] in chosen]


def test_frame_locations_name_only_frames_inside_containers_and_accept_frames_without_the_columns(tmp_path):
    con = duckdb.connect()
    frames = [
        {"image_id": "a", "image_path": "s/s.sens", "byte_offset": 1024, "byte_length": 300},
        {"image_id": "b", "image_path": "s/s.sens", "byte_offset": 2048, "byte_length": 310},
        {"image_id": "c", "image_path": "c.jpg", "byte_offset": None, "byte_length": None},
    ]
    pq.write_table(pa.Table.from_pylist(frames), tmp_path / "new.parquet")
    assert frame_locations(con, [str(tmp_path / "new.parquet")], ["a", "c", "x"]) == {"a": (1024, 300)}
    assert frame_locations(con, [str(tmp_path / "new.parquet")], []) == {}
    # Frames an OVAL before container support wrote have no byte_offset column: no frame is inside one.
    pq.write_table(pa.Table.from_pylist([{"image_id": "a", "image_path": "a.jpg"}]), tmp_path / "old.parquet")
    assert not has_column(con, [str(tmp_path / "old.parquet")], "byte_offset")
    assert frame_locations(con, [str(tmp_path / "old.parquet")], ["a"]) == {}
