"""The judge ablation: the judge stage re-run on a golden set's objects under each judge variant.

Each variant flips one design choice off the paper's base configuration (appendix "Quality Check", table
"Controlled Quality Check prompt ablation"); `deployed` is OVAL's default judge. A variant's verdicts are
cached in `<golden>/ablation/<variant>-<fingerprint>.parquet`, the fingerprint covering the judge's code
version, the variant's config, the judge model's identity and the golden objects (not the human verdicts),
so adding a variant computes only that one and editing `human_correct` recomputes nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import defaultdict
from typing import Any, Literal

import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field

from oval.adapters import build_adapter
from oval.config import JudgeConfig, ModelsConfig, RunConfig
from oval.ids import stable_hash
from oval.imaging import ImageDecodeError, read_image
from oval.reports.agreement import BOOTSTRAP
from oval.reports.bootstrap import RESAMPLES, SEED, counts_by_image, paired_difference
from oval.reports.golden import load_golden, pixel_of
from oval.reports.runs import ReportError
from oval.schemas import GoldenRow, JudgmentRow, to_table
from oval.stages import JudgeStage, ShardBatch

# The paper's base row: per object, the point drawn, point + label, reason after; near-duplicate
# suppression is part of the deployed combination ("... no voting, and near-duplicate suppression"), not of
# the base every row flips one choice off.
BASE: dict[str, Any] = {
    "query_mode": "per_object",
    "image": "annotated",
    "reasoning": "after",
    "pixel_grounding": False,
    "dedup": False,
}
VARIANTS: dict[str, dict[str, Any]] = {
    "base": BASE,
    "batch": {**BASE, "query_mode": "per_image"},
    "plain": {**BASE, "image": "plain"},
    "reason-none": {**BASE, "reasoning": "none"},
    "reason-first": {**BASE, "reasoning": "first"},
    "abstain": {**BASE, "allow_abstain": True},
    "zoom-0.25": {**BASE, "zoom": 0.25},
    "zoom-0.50": {**BASE, "zoom": 0.5},
    "super-resolution": {**BASE, "super_resolution": True},
    "pixel-grounding": {**BASE, "pixel_grounding": True},
    "votes-5": {**BASE, "votes": 5},
    "deployed": {},
}
DESCRIPTIONS = {
    "base": "per-object, annotated image, point + label, reason after",
    "batch": "query mode: one call per image",
    "plain": "image: plain (no point drawn)",
    "reason-none": "reasoning: none",
    "reason-first": "reasoning: reason first",
    "abstain": "abstention: allow skip",
    "zoom-0.25": "zoom on object: crop 0.25",
    "zoom-0.50": "zoom on object: crop 0.50",
    "super-resolution": "super-resolution: the view upscaled 2x",
    "pixel-grounding": "pixel coordinates in the prompt",
    "votes-5": "majority of 5 votes",
    "deployed": "OVAL's default judge (plain, reason first, pixel grounding, dedup)",
}


CACHE_FORMAT = 2  # 2: verdict rows carry the golden row's anchor method


def variant_config(name: str) -> JudgeConfig:
    if name not in VARIANTS:
        raise ReportError(f"unknown judge variant {name!r}; known: {', '.join(VARIANTS)}")
    return JudgeConfig(**VARIANTS[name])


class JudgeBackend(BaseModel):
    """Which judge the ablation runs: the demo's fake, or the real one of a models config (Qwen3-VL on vLLM)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    adapters: Literal["fake", "real"] = "fake"
    models: ModelsConfig = Field(default_factory=ModelsConfig)
    # A real backend without a judge endpoint is refused where every adapter is built (MissingModel).


def _run_config(golden_dir: str, judge: JudgeConfig, backend: JudgeBackend) -> RunConfig:
    return RunConfig(
        dataset="golden",
        root=golden_dir,
        run_dir=os.path.join(golden_dir, "ablation"),
        judge=judge,
        adapters=backend.adapters,
        models=backend.models,
    )


def objects_digest(rows: list[GoldenRow]) -> str:
    """What the judge sees of the golden set: everything but the human verdicts."""
    payload = [r.model_dump(exclude={"human_correct"}) for r in rows]
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def variant_fingerprint(
    golden_dir: str, rows: list[GoldenRow], judge: JudgeConfig, backend: JudgeBackend | None = None
) -> str:
    backend = backend or JudgeBackend()
    identity = build_adapter("judge", backend.adapters, judge=judge, models=backend.models).identity()
    return stable_hash(
        "ablation",
        CACHE_FORMAT,
        JudgeStage.version,
        judge.model_dump_json(),
        json.dumps(identity, sort_keys=True),
        objects_digest(rows),
        length=16,
    )


def judge_golden(
    golden_dir: str, judge: JudgeConfig, backend: JudgeBackend | None = None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The judge stage's verdicts on every golden object under `judge`, image by image and proposer by proposer
    (as in the run, where each proposer's objects were judged together), and the objects whose judging failed
    (after the adapter's retries) as error rows."""
    rows = load_golden(golden_dir)
    backend = backend or JudgeBackend()
    stage = JudgeStage(_run_config(golden_dir, judge, backend))  # the stage reads only its judge slice
    stage.setup({"judge": build_adapter("judge", backend.adapters, judge=judge, models=backend.models)})
    # As in the runs: each run's objects of an image judged together (an interior and a centre run of the
    # same images share object ids, so their anchor method keeps them apart).
    groups: dict[tuple[str, str, str | None], list[GoldenRow]] = defaultdict(list)
    for r in rows:
        groups[(r.image_id, r.proposer, r.anchor_method)].append(r)
    out: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    images: dict[str, Any] = {}
    for (image_id, _, method), objs in groups.items():
        if image_id not in images:
            try:
                images[image_id] = read_image(golden_dir, objs[0].image_path)  # checked by load_golden
            except ImageDecodeError as exc:
                images[image_id] = exc
        objects = [
            {
                "image_id": image_id,
                "object_id": o.object_id,
                "anchor_px_x": pixel_of(o.anchor_x, o.width),
                "anchor_px_y": pixel_of(o.anchor_y, o.height),
                "anchor_x": o.anchor_x,
                "anchor_y": o.anchor_y,
            }
            for o in objs
        ]
        descriptions = [{"object_id": o.object_id, "label": o.label, "description": o.description} for o in objs]
        batch = ShardBatch(
            shard_id=0,
            frames=[],
            tables={"objects": pa.Table.from_pylist(objects), "descriptions": pa.Table.from_pylist(descriptions)},
            images={image_id: images[image_id]},
        )
        result = stage.process(batch)
        out += [{**r, "anchor_method": method} for r in result.rows]
        errors += [{**e, "anchor_method": method} for e in result.errors]
    return out, errors


def cache_path(golden_dir: str, name: str, fingerprint: str) -> str:
    return os.path.join(golden_dir, "ablation", f"{name}-{fingerprint}.parquet")


def write_cache(path: str, rows: list[dict[str, Any]]) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{os.path.dirname(path)}/.{os.path.basename(path)}.tmp-{os.getpid()}"
    table = to_table(JudgmentRow, [{k: v for k, v in r.items() if k != "anchor_method"} for r in rows])
    table = table.append_column("anchor_method", pa.array([r.get("anchor_method") for r in rows], pa.string()))
    pq.write_table(table, tmp)
    os.replace(tmp, path)


__all__ = [
    "DESCRIPTIONS",
    "JudgeBackend",
    "VARIANTS",
    "cache_path",
    "judge_golden",
    "variant_config",
    "variant_fingerprint",
    "write_cache",
]


ABLATION_COLUMNS = ("balanced_accuracy", "recall_bad", "recall_good", "kappa", "agreement", "mcc", "coverage", "n")
LEAD_METRIC = "balanced_accuracy"  # the paper's table leads with it


def ablation_report(golden_dir: str, verdicts: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """One row per variant: the paper's ablation columns against the golden set's human verdicts."""
    from oval.reports.agreement import golden_table
    from oval.reports.db import report_connection
    from oval.reports.metrics import agreement

    golden = load_golden(golden_dir)
    con = report_connection(golden_dir)
    con.register("golden_rows", golden_table(golden))
    table = pa.table(
        {
            "variant": [name for name, rows in verdicts.items() for _ in rows],
            "object_id": [r["object_id"] for rows in verdicts.values() for r in rows],
            "verdict": [r["verdict"] for rows in verdicts.values() for r in rows],
            "anchor_method": [r.get("anchor_method") for rows in verdicts.values() for r in rows],
        },
        schema=pa.schema(
            [
                ("variant", pa.string()),
                ("object_id", pa.string()),
                ("verdict", pa.string()),
                ("anchor_method", pa.string()),
            ]
        ),
    )
    con.register("variant_verdicts", table)
    con.execute(
        "CREATE TEMP TABLE judged AS SELECT g.human_correct AS good, g.image_id, v.variant, v.verdict "
        "FROM golden_rows g JOIN variant_verdicts v ON g.object_id = v.object_id "
        "AND g.anchor_method IS NOT DISTINCT FROM v.anchor_method WHERE g.human_correct IS NOT NULL"
    )
    by_variant = {r["variant"]: r for r in agreement(con, "judged", ("variant",))}
    per_image = counts_by_image(con, "judged", "variant")
    rows = []
    for name in verdicts:
        if name not in by_variant:
            continue
        row = {"variant": name, "change": DESCRIPTIONS.get(name, ""), **by_variant[name]}
        if name != "base" and "base" in per_image:
            # Paired over the same golden images: is this variant's difference from base real?
            row["vs_base"] = paired_difference(per_image["base"], per_image.get(name, {}))
        rows.append(row)
    return {
        "golden": golden_dir,
        "golden_objects": sum(r.human_correct is not None for r in golden),
        "variants": rows,
        "significance": {
            **BOOTSTRAP,
            "test": "paired bootstrap over images, variant - base; significant when the 95% interval excludes 0",
        },
    }


def versus_base(row: dict[str, Any], metric: str = LEAD_METRIC) -> tuple[str, str]:
    """The lead metric's difference from base with its interval, and whether it is significant."""
    diff = row.get("vs_base", {}).get(metric)
    if not diff or diff["difference"] is None:
        return "", ""
    ci = diff["ci"]
    text = f"{diff['difference']:+.3f}" + (f" [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "")
    return text, "yes" if diff["significant"] else "no"


def ablation_markdown(report: dict[str, Any]) -> str:
    from oval.reports.agreement import fmt

    lines = [
        f"# Judge ablation on {report['golden']} ({report['golden_objects']} judged objects)",
        "",
        "| variant | change | " + " | ".join(ABLATION_COLUMNS) + f" | {LEAD_METRIC} vs base | significant |",
        "|---|---|" + "---:|" * len(ABLATION_COLUMNS) + "---:|---|",
    ]
    for row in report["variants"]:
        diff, significant = versus_base(row)
        lines.append(
            f"| {row['variant']} | {row['change']} | "
            + " | ".join(fmt(row[c]) for c in ABLATION_COLUMNS)
            + f" | {diff} | {significant} |"
        )
    lines += ["", f"Differences from base: {report['significance']['test']} ({RESAMPLES} resamples, seed {SEED})."]
    return "\n".join(lines) + "\n"
