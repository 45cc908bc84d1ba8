"""Round trips through a real Label Studio server: export tasks, review them through its API, import back."""

import json
import os
import shutil

from typer.testing import CliRunner

from oval.cli.main import app
from oval.reports.golden import load_golden, write_golden

runner = CliRunner()


def _project(client, folder) -> int:
    config = (folder / "labeling-config.xml").read_text()
    r = client.post("/api/projects", json={"title": "oval review", "label_config": config})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    r = client.post(f"/api/projects/{pid}/import", json=json.loads((folder / "tasks.json").read_text()))
    assert r.status_code == 201, r.text
    return pid


def _tasks(client, pid) -> list[dict]:
    r = client.get("/api/tasks", params={"project": pid, "page_size": 1000})
    assert r.status_code == 200, r.text
    return [client.get(f"/api/tasks/{t['id']}").json() for t in r.json()["tasks"]]


def test_a_golden_set_reviewed_in_label_studio_comes_back_as_human_verdicts(label_studio, golden, demo_run, tmp_path):
    """The demo golden set's verdicts blanked, its tasks imported into Label Studio, each region answered
    through the API as the original verdict says, the project exported and imported back: the golden set
    and `report golden` on it are exactly the original's."""
    original = load_golden(str(golden))
    folder = tmp_path / "golden"
    shutil.copytree(golden, folder, ignore=shutil.ignore_patterns("ablation", "reports"))
    write_golden(str(folder), [r.model_copy(update={"human_correct": None}) for r in original])

    out = tmp_path / "ls"
    result = runner.invoke(app, ["export", "labelstudio", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"{len(original)} objects on {len({r.image_id for r in original})} images" in result.output
    client = label_studio.client()
    pid = _project(client, out)
    # Images as local files: a storage on the golden images, then the task's own URL serves the picture.
    storage = {"project": pid, "path": str(folder / "images"), "title": "golden", "use_blob_urls": False}
    assert client.post("/api/storages/localfiles", json=storage).status_code == 201
    tasks = _tasks(client, pid)
    assert len(tasks) == len({r.image_id for r in original})
    root = label_studio.document_root
    picture = client.get(tasks[0]["data"]["image"].replace("?d=", f"?d={os.path.relpath(folder, root)}/"))
    assert picture.status_code == 200 and picture.content[:4] == b"\x89PNG"

    truth = {(r.image_id, f"m{r.marker}"): r.human_correct for r in original}
    for task in tasks:
        (prediction,) = task["predictions"]
        result = list(prediction["result"])
        for region in [r for r in result if r["from_name"] == "anchor"]:
            answer = truth[(task["data"]["image_id"], region["id"])]
            result.append(
                {
                    **{k: region[k] for k in ("id", "to_name", "original_width", "original_height", "image_rotation")},
                    "from_name": "human_correct",
                    "type": "choices",
                    "value": {
                        **{k: region["value"][k] for k in ("x", "y", "width")},
                        "choices": ["correct" if answer else "wrong"],
                    },
                }
            )
        r = client.post(f"/api/tasks/{task['id']}/annotations", json={"result": result})
        assert r.status_code == 201, r.text
    exported = client.get(f"/api/projects/{pid}/export", params={"exportType": "JSON"})
    assert exported.status_code == 200
    (tmp_path / "export.json").write_bytes(exported.content)

    result = runner.invoke(
        app, ["golden", "import-labelstudio", str(tmp_path / "export.json"), "--golden", str(folder)]
    )
    assert result.exit_code == 0, result.output
    assert f"{len(original)} objects answered" in result.output and "0 still empty" in result.output
    assert load_golden(str(folder)) == original
    for g, name in ((golden, "a"), (folder, "b")):
        res = runner.invoke(
            app, ["report", "golden", str(demo_run), "--golden", str(g), "--out", str(tmp_path / name)]
        )
        assert res.exit_code == 0, res.output
    a, b = (json.loads((tmp_path / n / "golden.json").read_text())["overall"] for n in "ab")
    assert a == b


def test_a_runs_objects_import_as_predictions_with_every_field(label_studio, demo_run, demo_root, tmp_path):
    import duckdb

    out = tmp_path / "ls"
    result = runner.invoke(
        app, ["export", "labelstudio", str(demo_run), "--out", str(out), "--url-prefix", "http://images.example/demo"]
    )
    assert result.exit_code == 0, result.output
    rows = duckdb.sql(
        f"select object_id, image_id, label, description, verdict, reason, anchor_x, anchor_y "
        f"from '{demo_run}/annotations/*.parquet'"
    ).fetchall()
    client = label_studio.client()
    pid = _project(client, out)
    tasks = _tasks(client, pid)
    assert len(tasks) == len({r[1] for r in rows})
    regions = {}
    for task in tasks:
        assert task["data"]["image"].startswith("http://images.example/demo/images/scene")
        for r in task["predictions"][0]["result"]:
            regions.setdefault(r["id"], {})[r["from_name"]] = r["value"]
    assert len(regions) == len(rows)
    for oid, _, label, description, verdict, reason, ax, ay in rows:
        got = regions[oid]
        assert (got["anchor"]["x"], got["anchor"]["y"]) == (ax / 10, ay / 10)
        assert got["label"]["text"] == [label] and got["description"]["text"] == [description]
        assert got["verdict"]["choices"] == [verdict] and got["reason"]["text"] == [reason]


def test_bad_reviews_are_named_and_change_nothing(golden, tmp_path):
    folder = tmp_path / "golden"
    shutil.copytree(golden, folder, ignore=shutil.ignore_patterns("ablation", "reports"))
    before = (folder / "golden.csv").read_text()
    row = load_golden(str(folder))[0]

    def review(region, choice):
        ann = {"id": 1, "result": [{"id": region, "from_name": "human_correct", "value": {"choices": [choice]}}]}
        return [{"id": 7, "data": {"image_id": row.image_id}, "annotations": [ann]}]

    for export, message in (
        (review("m999", "correct"), "task 7: region m999 of image"),
        (review(f"m{row.marker}", "maybe"), "human_correct is 'maybe', not correct or wrong"),
        ({"tasks": []}, "not a Label Studio JSON export"),
    ):
        (tmp_path / "e.json").write_text(json.dumps(export))
        result = runner.invoke(
            app, ["golden", "import-labelstudio", str(tmp_path / "e.json"), "--golden", str(folder)]
        )
        assert result.exit_code == 2 and message in result.output, result.output
        assert (folder / "golden.csv").read_text() == before
    (tmp_path / "e.json").write_text("not json")
    result = runner.invoke(app, ["golden", "import-labelstudio", str(tmp_path / "e.json"), "--golden", str(folder)])
    assert result.exit_code == 2 and "not a Label Studio JSON export" in result.output


def test_a_folder_that_is_neither_a_run_nor_a_golden_set_is_named(tmp_path):
    result = runner.invoke(app, ["export", "labelstudio", str(tmp_path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "not an OVAL run directory" in result.output


def test_a_runs_tasks_are_streamed_to_the_bytes_json_would_write(demo_run, tmp_path, monkeypatch):
    """A run's tasks are written image by image as DuckDB returns its objects in batches (here of 7 rows, so
    an image's objects span batches): the file is what `json.dumps(tasks, indent=1)` gives, one task per
    image with all of its objects, in image path order; no task at all gives an empty list."""
    import duckdb

    import oval.interchange.labelstudio as labelstudio

    monkeypatch.setattr(labelstudio, "BATCH", 7)
    result = runner.invoke(app, ["export", "labelstudio", str(demo_run), "--out", str(tmp_path / "small")])
    assert result.exit_code == 0, result.output
    monkeypatch.undo()
    result = runner.invoke(app, ["export", "labelstudio", str(demo_run), "--out", str(tmp_path / "one")])
    assert result.exit_code == 0, result.output
    data = (tmp_path / "small" / "tasks.json").read_bytes()
    assert data == (tmp_path / "one" / "tasks.json").read_bytes()
    tasks = json.loads(data)
    assert json.dumps(tasks, indent=1).encode() == data
    per_image = dict(
        duckdb.sql(f"select image_id, count(*) from '{demo_run}/annotations/*.parquet' group by 1").fetchall()
    )
    got = {
        t["data"]["image_id"]: sum(r["from_name"] == "anchor" for r in t["predictions"][0]["result"]) for t in tasks
    }
    assert got == per_image and len(tasks) == len(per_image)  # one task per image, no image split over two
    assert [t["data"]["image_path"] for t in tasks] == sorted(t["data"]["image_path"] for t in tasks)
    assert f"{sum(per_image.values())} objects on {len(per_image)} images" in result.output

    empty = labelstudio.write_project(str(tmp_path / "none"), iter([]))
    assert (empty.tasks, empty.objects) == (0, 0) and (tmp_path / "none" / "tasks.json").read_text() == "[]"
