"""Label Studio round trips: a run's or a golden set's objects as tasks with predictions, and reviews back.

One task per image. Each object is a region: a keypoint at its anchor (`keypointlabels`, percentages of
the image, which are exactly OVAL's 0-1000 coordinates / 10), with per-region fields for the noun phrase,
the short description, the judge's verdict and reason, and the reviewer's answer (`human_correct`:
correct / wrong, the golden protocol's question). Predictions are what OVAL says; a reviewer submits an
annotation that keeps the regions and picks `correct` or `wrong` for each.

Region ids name the object inside its task: `m<marker>` for a golden set (the number on its overlay),
the object id for a run. `import_review` reads a Label Studio JSON export back into a golden set's
`human_correct`, every row validated as `golden.csv` is, and every problem reported at once.
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any
from urllib.parse import quote

from oval.interchange.objects import COLUMNS, RunSource, run_sources
from oval.mixtures.paths import relative_image
from oval.reports.db import report_connection
from oval.reports.golden import GoldenError, load_golden, write_golden
from oval.schemas import GoldenRow

REVIEW = "human_correct"
TASKS, CONFIG = "tasks.json", "labeling-config.xml"
ANSWERS = {"correct": True, "wrong": False}
POINT_SIZE = 0.8  # keypoint size, percent of the image width

LABEL_CONFIG = f"""<View>
  <Header value="Is the point on one real object, does the noun phrase name it, and does the description fit it?"/>
  <Image name="image" value="$image" zoom="true" zoomControl="true"/>
  <KeyPointLabels name="anchor" toName="image" strokeWidth="2" opacity="1">
    <Label value="object" background="#ff2d55"/>
  </KeyPointLabels>
  <View visibleWhen="region-selected">
    <Header value="OVAL's pseudo-label"/>
    <TextArea name="label" toName="image" perRegion="true" editable="true" maxSubmissions="1" rows="1"/>
    <TextArea name="description" toName="image" perRegion="true" editable="true" maxSubmissions="1" rows="2"/>
    <Choices name="verdict" toName="image" perRegion="true" choice="single" showInline="true">
      <Choice value="accept"/>
      <Choice value="reject"/>
      <Choice value="skip"/>
    </Choices>
    <TextArea name="reason" toName="image" perRegion="true" editable="true" maxSubmissions="1" rows="2"/>
    <Header value="Your verdict: point, noun phrase and description all correct?"/>
    <Choices name="{REVIEW}" toName="image" perRegion="true" choice="single" showInline="true">
      <Choice value="correct"/>
      <Choice value="wrong"/>
    </Choices>
  </View>
</View>
"""


def image_url(rel: str, url_prefix: str | None) -> str:
    """Where Label Studio finds an image: under `url_prefix`, or its local-files endpoint (paths relative to
    LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT)."""
    if url_prefix:
        return f"{url_prefix.rstrip('/')}/{quote(rel)}"
    return f"/data/local-files/?d={quote(rel)}"


def _region(rid: str, obj: dict[str, Any]) -> list[dict[str, Any]]:
    w, h = obj["width"], obj["height"]
    where = {"x": obj["anchor_x"] / 10, "y": obj["anchor_y"] / 10, "width": POINT_SIZE}
    common = {"id": rid, "to_name": "image", "original_width": w, "original_height": h, "image_rotation": 0}
    out = [
        {**common, "from_name": "anchor", "type": "keypointlabels", "value": {**where, "keypointlabels": ["object"]}}
    ]
    for name in ("label", "description", "reason"):
        if obj.get(name):
            out.append({**common, "from_name": name, "type": "textarea", "value": {**where, "text": [obj[name]]}})
    if obj.get("verdict"):
        out.append(
            {**common, "from_name": "verdict", "type": "choices", "value": {**where, "choices": [obj["verdict"]]}}
        )
    return out


BATCH = 50_000  # rows fetched from DuckDB at a time: a run's tasks are streamed to tasks.json, never held


@dataclass
class Project:
    """What an export wrote."""

    tasks_path: str
    config_path: str
    tasks: int
    objects: int


def tasks(
    images: Iterable[tuple[str, str, list[tuple[str, dict[str, Any]]]]], url_prefix: str | None
) -> Iterator[dict[str, Any]]:
    """Tasks from (image_id, image path for the URL, [(region id, object)]) per image."""
    for image_id, rel, regions in images:
        result = [r for rid, obj in regions for r in _region(rid, obj)]
        yield {
            "data": {"image": image_url(rel, url_prefix), "image_id": image_id, "image_path": rel},
            "predictions": [{"model_version": "oval", "result": result}],
        }


def _images_of(source: RunSource, verdicts: tuple[str, ...] | None) -> Iterator[tuple[str, str, list]]:
    """The run's objects image by image: in (image path, image id, proposer, object id) order, so that an
    image's objects are adjacent and only one image's are held at a time."""
    where, params = source.where(verdicts)
    cursor = report_connection(source.run).execute(
        f"SELECT {', '.join(COLUMNS)} FROM read_parquet(?, union_by_name = true){where} "
        "ORDER BY image_path, image_id, proposer, object_id",
        [source.files, *params],
    )
    rows = (
        dict(zip(COLUMNS, values, strict=True))
        for batch in iter(lambda: cursor.fetchmany(BATCH), [])
        for values in batch
    )
    for image_id, objs in itertools.groupby(rows, key=lambda obj: obj["image_id"]):
        regions = [(obj["object_id"], obj) for obj in objs]
        yield image_id, relative_image(source.prefix, regions[0][1]["image_path"]), regions


def run_tasks(run_dir: str, verdicts: tuple[str, ...] | None, url_prefix: str | None) -> tuple[str, Iterator[dict]]:
    """The run's images' root and its tasks (one per image, region ids the object ids), streamed: the run is
    checked now, its objects are read as the tasks are written."""
    image_root, sources = run_sources([run_dir], "Label Studio")
    return image_root, tasks(_images_of(sources[0], verdicts), url_prefix)


def golden_tasks(golden_dir: str, url_prefix: str | None) -> list[dict]:
    """A golden set's objects, one task per image (its upright copy in the golden folder), regions `m<marker>`."""
    by_image: dict[str, list[GoldenRow]] = {}
    for row in load_golden(golden_dir):
        by_image.setdefault(row.image_id, []).append(row)
    return list(
        tasks(
            (
                (iid, rows[0].image_path, [(f"m{r.marker}", r.model_dump()) for r in rows])
                for iid, rows in by_image.items()
            ),
            url_prefix,
        )
    )


def write_project(out: str, task_list: Iterable[dict]) -> Project:
    """tasks.json (the bytes `json.dumps(tasks, indent=1)` gives, written task by task) and the labeling
    config in the local folder `out`, each whole or not at all."""
    from oval.rundir import RunStore

    os.makedirs(out, exist_ok=True)
    store = RunStore.open(out)
    n = objects = 0
    with store.atomic_writer(TASKS) as f:
        f.write(b"[")
        for task in task_list:
            # An element of a list indented by 1 is its own indent=1 text one space further in (a string
            # holds no raw newline: JSON escapes it).
            f.write((("\n " if n == 0 else ",\n ") + json.dumps(task, indent=1).replace("\n", "\n ")).encode())
            n += 1
            objects += sum(r["from_name"] == "anchor" for r in task["predictions"][0]["result"])
        f.write(b"\n]" if n else b"]")
    with store.atomic_writer(CONFIG) as f:
        f.write(LABEL_CONFIG.encode())
    return Project(os.path.join(out, TASKS), os.path.join(out, CONFIG), n, objects)


def _answers(task: dict[str, Any], where: str) -> tuple[dict[str, bool], list[str]]:
    """Region id -> the reviewer's answer, from the task's last submitted (not cancelled) annotation."""
    submitted = [a for a in task.get("annotations") or [] if not a.get("was_cancelled")]
    if not submitted:
        return {}, []
    latest = max(submitted, key=lambda a: (a.get("updated_at") or a.get("created_at") or "", a.get("id") or 0))
    answers, problems = {}, []
    for r in latest.get("result") or []:
        if r.get("from_name") != REVIEW:
            continue
        choice = (r.get("value", {}).get("choices") or [None])[0]
        if choice not in ANSWERS:
            problems.append(f"{where}: region {r.get('id')}: {REVIEW} is {choice!r}, not correct or wrong")
            continue
        answers[str(r.get("id"))] = ANSWERS[choice]
    return answers, problems


def import_review(export_path: str, golden_dir: str) -> tuple[int, int]:
    """Fill `human_correct` in `golden_dir` from a Label Studio JSON export of its tasks.

    Returns (objects answered, objects still empty). An answer for an unknown image or region, an answer
    that is neither correct nor wrong, or an export that is not Label Studio JSON is an error naming it;
    nothing is written unless every answer is good."""
    try:
        with open(export_path, encoding="utf-8") as f:
            exported = json.load(f)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GoldenError(f"{export_path}: not a Label Studio JSON export ({exc})") from exc
    if not isinstance(exported, list) or not all(isinstance(t, dict) and "data" in t for t in exported):
        raise GoldenError(f"{export_path}: not a Label Studio JSON export (expected a list of tasks with 'data')")
    rows = load_golden(golden_dir)
    keys = {(r.image_id, f"m{r.marker}"): k for k, r in enumerate(rows)}
    answers: dict[int, bool] = {}
    problems: list[str] = []
    for n, task in enumerate(exported, start=1):
        image_id = task["data"].get("image_id")
        where = f"{export_path}: task {task.get('id', n)}"
        got, bad = _answers(task, where)
        problems += bad
        for rid, value in got.items():
            k = keys.get((image_id, rid))
            if k is None:
                problems.append(f"{where}: region {rid} of image {image_id} is no object of {golden_dir}")
                continue
            answers[k] = value
    if problems:
        shown = "\n  ".join(problems[:20])
        raise GoldenError(f"{len(problems)} problem(s):\n  {shown}")
    updated = [r.model_copy(update={"human_correct": answers[k]}) if k in answers else r for k, r in enumerate(rows)]
    write_golden(golden_dir, updated)
    load_golden(golden_dir)  # validated as any golden.csv
    return len(answers), sum(r.human_correct is None for r in updated)


__all__ = ["LABEL_CONFIG", "Project", "golden_tasks", "image_url", "import_review", "run_tasks", "write_project"]
