"""Running the judge ablation's variants in parallel on Ray, each cached by its fingerprint."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import pyarrow.parquet as pq

from oval.ablation.variants import (
    JudgeBackend,
    cache_path,
    judge_golden,
    variant_config,
    variant_fingerprint,
    write_cache,
)
from oval.config import JudgeConfig
from oval.pipeline.quiet import native_stderr_to
from oval.reports.golden import load_golden


def _judge_task(golden_dir: str, judge_json: str, backend_json: str) -> tuple[list[dict], list[dict]]:
    return judge_golden(
        golden_dir, JudgeConfig.model_validate_json(judge_json), JudgeBackend.model_validate_json(backend_json)
    )


@dataclass
class AblationRun:
    verdicts: dict[str, list[dict[str, Any]]]  # variant -> judgment rows
    computed: list[str]  # variants not found in the cache
    failed: dict[str, list[dict[str, Any]]] = field(default_factory=dict)  # variant -> error rows, if any


def run_ablation(
    golden_dir: str, names: list[str], ray_address: str | None = None, backend: JudgeBackend | None = None
) -> AblationRun:
    """Verdicts per variant on the golden objects. A variant is cached only when every object was judged, so
    objects whose judging failed (a server down, an answer that never parsed) are retried by the next run."""
    backend = backend or JudgeBackend()
    rows = load_golden(golden_dir)
    configs = {name: variant_config(name) for name in names}
    paths = {
        name: cache_path(golden_dir, name, variant_fingerprint(golden_dir, rows, cfg, backend))
        for name, cfg in configs.items()
    }
    results = {name: pq.read_table(p).to_pylist() for name, p in paths.items() if os.path.exists(p)}
    failed: dict[str, list[dict[str, Any]]] = {}
    missing = [name for name in names if name not in results]
    if missing:
        from oval.pipeline.execute import init_ray, run_tasks

        os.makedirs(os.path.join(golden_dir, "ablation"), exist_ok=True)
        with native_stderr_to(os.path.join(golden_dir, "ablation", "ray.log")):
            init_ray(ray_address)
            calls = {
                name: (golden_dir, configs[name].model_dump_json(), backend.model_dump_json()) for name in missing
            }
            for name, (verdicts, errors) in run_tasks(_judge_task, calls, num_cpus=0.5):
                results[name] = verdicts
                if errors:
                    failed[name] = errors
                else:
                    write_cache(paths[name], verdicts)
    return AblationRun({name: results[name] for name in names}, missing, failed)


__all__ = ["AblationRun", "run_ablation"]
