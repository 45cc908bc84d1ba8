"""Run configuration: one frozen pydantic model per stage, composed into `RunConfig`.

Every field has a description (docs/configuration.md is generated from them by `python -m oval.reference`)
and unknown keys are errors. A stage's config enters its fingerprint, so changing it recomputes that stage
and what follows.
"""

from __future__ import annotations

import json
import os
from typing import Any, Literal, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

MAX_FRAMES = 10**12  # far above any dataset; a larger --limit is a typo, not a request
MAX_CONFIG_BYTES = 1024 * 1024  # a config file is a few KB; anything this large is not one
AdapterKind = Literal["detector", "segmentor", "captioner", "condenser", "judge", "pools"]


class _Config(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Resources(_Config):
    """Ray resources of one stage's worker pool."""

    concurrency: int = Field(default=1, ge=1, description="Number of workers (Ray actors) for the stage.")
    num_cpus: float = Field(
        default=0.25,
        gt=0,
        description="CPUs reserved per worker; its OpenCV calls use that many threads (at least 1).",
    )
    num_gpus: float = Field(default=0.0, ge=0, description="GPUs reserved per worker (real GPU adapters).")
    shards_in_flight: int = Field(
        default=1,
        ge=1,
        le=8,
        description="Shards one worker works on at once, each in a thread (describe and judge only): above 1, "
        "a worker sends the next shard's requests while the last answers of the previous one return, so its "
        "model server stays busy across shard boundaries. The adapter's max_concurrency still caps what is in "
        "flight; a worker holds that many shards' images at once.",
    )


class ProposeConfig(_Config):
    sparse_min_area: int = Field(default=400, ge=1, description="Sparse: smallest detection kept, in pixels.")
    sparse_max_detections: int | None = Field(
        default=None,
        ge=1,
        description="Sparse: most detections kept per image (none = no cap; the paper reports 11.56 on COCO).",
    )
    dense_budget: int = Field(default=40, ge=1, description="Dense: proposal budget per image.")
    dense_min_area: int = Field(default=60, ge=1, description="Dense: smallest uncovered region worth a query point.")
    dense_points_per_round: int = Field(
        default=8, ge=1, description="Dense: query points sampled per round in the uncovered regions."
    )
    dense_point_spacing: float = Field(
        default=1 / 32,
        gt=0,
        le=1,
        description="Dense: least distance between two query points of a round, as a fraction of the image's "
        "longer side (SAM's automatic mask generator prompts a 32x32 grid).",
    )
    dense_seed: int = Field(default=0, description="Dense: seed of the query-point sampler.")
    dense_max_rounds: int = Field(
        default=200,
        ge=1,
        description="Dense: safety bound on rounds; the loop ends at the budget or when no uncovered region "
        "of dense_min_area is left.",
    )
    dense_max_overlap: float = Field(
        default=0.5, gt=0, le=1, description="Dense: a mask overlapping covered pixels more than this is dropped."
    )
    dense_min_score: float = Field(
        default=0.55, ge=0, le=1, description="Dense: smallest predicted mask quality kept."
    )


class AnchorConfig(_Config):
    method: Literal["interior", "center"] = Field(
        default="interior",
        description="interior = most interior mask pixel (distance-transform maximum); center = bounding-box centre.",
    )


class DescribeConfig(_Config):
    max_label_words: int = Field(default=6, ge=1, description="A label longer than this is a parse error.")
    max_asks: int = Field(
        default=2,
        ge=1,
        description="Times a caption or condensed answer that fails validation (empty, looping, too long) is "
        "asked for before the object is recorded as a parse error.",
    )


class JudgeConfig(_Config):
    """The judge's design choices; each is a switch of the paper's Quality Check ablation."""

    query_mode: Literal["per_object", "per_image"] = Field(
        default="per_object", description="One call per object or per image."
    )
    image: Literal["plain", "annotated"] = Field(
        default="plain", description="Plain image, or with the anchor point drawn."
    )
    reasoning: Literal["none", "after", "first"] = Field(
        default="first", description="No reason, reason after, or reason first."
    )
    allow_abstain: bool = Field(default=False, description="Whether the judge may answer 'skip'.")
    zoom: float | None = Field(
        default=None, gt=0, le=1, description="Crop around the object to this share of the frame."
    )
    super_resolution: bool = Field(
        default=False, description="Upscale the judge's view 2x (bicubic) before judging, with or without zoom."
    )
    pixel_grounding: bool = Field(default=True, description="Give the anchor's pixel coordinates in the prompt.")
    votes: int = Field(default=1, ge=1, description="Majority vote over this many samples.")
    dedup: bool = Field(default=True, description="Reject near-duplicates of an image's objects without a judge call.")
    dedup_distance: int = Field(
        default=25, ge=0, description="Anchors of one label closer than this (0-1000 units) are duplicates."
    )


class PoolsConfig(_Config):
    hard_negatives: int = Field(default=3, ge=0, description="Most hard negatives kept per object.")
    synonyms: int = Field(default=3, ge=0, description="Most synonyms kept per object.")
    distractors: int = Field(
        default=3, ge=0, description="Random distractors drawn per object from the run's vocabulary."
    )


class FakeConfig(_Config):
    """Behaviour of the deterministic fake adapters (tests and demo)."""

    caption_category_error_rate: float = Field(
        default=0.12, ge=0, le=1, description="Share of captions naming the runner-up category."
    )
    caption_colour_error_rate: float = Field(
        default=0.06, ge=0, le=1, description="Share of captions with a wrong colour."
    )
    judge_noise: float = Field(default=0.06, ge=0, le=1, description="Share of judge verdicts flipped on purpose.")
    instant: bool = Field(
        default=False, description="Benchmark: fixed answers at zero model cost (the overhead measurement)."
    )
    # Fault injection emulates a flaky server or a dying worker; it is not part of any adapter's identity, so
    # turning it off for a `resume --failed-only` keeps every committed shard valid.
    fault_kinds: list[AdapterKind] = Field(
        default_factory=list, description="Fault injection: adapter kinds that misbehave, e.g. [captioner, judge]."
    )
    transient_failure_rate: float = Field(
        default=0.0, ge=0, le=1, description="Fault injection: share of items whose first calls fail transiently."
    )
    transient_failures: int = Field(
        default=2, ge=1, description="Fault injection: how many calls of such an item fail before one succeeds."
    )
    permanent_failure_rate: float = Field(
        default=0.0, ge=0, le=1, description="Fault injection: share of items whose every call fails."
    )
    malformed_output_rate: float = Field(
        default=0.0,
        ge=0,
        le=1,
        description="Fault injection: share of items whose first answer is malformed (an empty caption, a "
        "looping label).",
    )
    crash_file: str | None = Field(
        default=None,
        description="Fault injection: if this file does not exist, the first faulty call creates it and kills "
        "its worker process.",
    )


class RetryConfig(_Config):
    """How adapters retry transient failures (timeouts, connection errors, HTTP 429 and 5xx)."""

    max_attempts: int = Field(default=4, ge=1, description="Calls per item before it is recorded as failed.")
    initial_backoff_s: float = Field(default=0.5, ge=0, description="Wait before the first retry, in seconds.")
    max_backoff_s: float = Field(default=20.0, ge=0, description="Longest wait between two attempts, in seconds.")
    multiplier: float = Field(default=2.0, ge=1, description="Growth of the wait after each failed attempt.")
    jitter: float = Field(
        default=0.5, ge=0, le=1, description="Random share taken off each wait, so workers do not retry in step."
    )
    down_after: int = Field(
        default=32,
        ge=1,
        description="Requests to one endpoint in a row that end unanswered (refused, timed out, or 429/5xx on every "
        "attempt) before it is taken as down: the shard being computed then fails as a whole and the next run "
        "computes it again, instead of every one of its records being recorded as failed.",
    )
    down_probe_s: float = Field(
        default=30.0,
        ge=0,
        description="While an endpoint is down, its new requests wait this many seconds from the last unanswered "
        "one before they are sent: a server back by then is used again at once (one answer brings it back), and one "
        "still down fails the next shard too.",
    )


class OnnxModelConfig(_Config):
    """An ONNX export run by ONNX Runtime inside the stage's Ray actors."""

    path: str = Field(description="The .onnx file.")
    providers: list[str] = Field(
        default_factory=lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"],
        description="Execution providers in order of preference; a fallback from the first is logged.",
    )
    intra_op_threads: int = Field(default=0, ge=0, description="ONNX Runtime intra-op threads (0 = its default).")


class DetectorModelConfig(OnnxModelConfig):
    conf: float = Field(default=0.25, ge=0, le=1, description="Smallest class score kept.")
    iou: float = Field(default=0.7, gt=0, le=1, description="IoU above which NMS drops the weaker box.")
    max_det: int = Field(default=300, ge=1, description="Most detections per image after NMS.")
    agnostic_nms: bool = Field(
        default=True,
        description=(
            "NMS across classes, as ultralytics' YOLOE predict does by default (overlapping open-vocabulary "
            "classes such as 'chair' and 'armchair' would otherwise both keep the same object); false: per class."
        ),
    )


class SegmentorModelConfig(_Config):
    """SAM as two ONNX graphs: the image encoder and the official prompt decoder export."""

    encoder: str = Field(description="Image encoder .onnx (input [1,3,1024,1024] -> image_embeddings).")
    decoder: str = Field(description="Prompt decoder .onnx (segment-anything's export_onnx_model.py signature).")
    providers: list[str] = Field(
        default_factory=lambda: ["CUDAExecutionProvider", "CPUExecutionProvider"],
        description="Execution providers in order of preference.",
    )
    points_per_call: int = Field(default=16, ge=1, description="Query points decoded per decoder call.")
    stability_thresh: float = Field(
        default=0.95,
        ge=0,
        le=1,
        description="Masks whose stability (IoU of logits > +1 and > -1, as SAM's generator) is lower score 0.",
    )


class EndpointConfig(_Config):
    """An OpenAI-compatible chat server (vLLM, DAM's dam_server.py)."""

    base_url: str = Field(description="Server URL: http://host:8000/v1 for vLLM, http://host:8000 for DAM.")
    model: str = Field(description="Model name the server expects.")
    api_key_env: str | None = Field(
        default=None, description="Environment variable holding the API key (never the key itself)."
    )
    timeout_s: float = Field(default=120.0, gt=0, description="Per-request timeout in seconds.")
    max_concurrency: int = Field(
        default=32,
        ge=1,
        description=(
            "Requests in flight per worker. Set the workers' total to about twice the server's batch limit "
            "(vLLM's --max-num-seqs), so its queue stays full while a client turns answers into new requests."
        ),
    )
    max_tokens: int = Field(default=512, ge=1, description="Most tokens the model may generate per answer.")
    max_response_chars: int = Field(
        default=20000, ge=1, description="An answer longer than this is an error, not a label."
    )
    temperature: float = Field(default=0.0, ge=0, description="Sampling temperature (votes > 1 use at least 0.7).")
    parse_attempts: int = Field(default=2, ge=1, description="Times an answer that is not valid JSON is asked for.")


class CaptionerEndpointConfig(EndpointConfig):
    """DescribeAnything's dam_server.py: an OpenAI-compatible endpoint that also sees only what its vision
    encoder takes in."""

    view_size: int | None = Field(
        default=384,
        ge=32,
        description=(
            "Side in px of the square each of DAM's two views (the image and the focal crop) is resized to: "
            "SigLIP's 384 in DAM-3B's image processor. Each request image is downscaled so neither view "
            "falls below it (oval/adapters/real/dam_view.py); null sends every image at full resolution."
        ),
    )
    view_steps: int | None = Field(
        default=4,
        ge=1,
        le=64,
        description=(
            "Downscale factors per halving that a request image may take: each object's factor is rounded up "
            "to the next 2^(-k/view_steps), which keeps both views at least view_size, so a frame's objects "
            "share a few sizes and the frame is deflated once per size. 4 sent 5% more bytes than each "
            "object's own factor and saved 18-38% of the encoding CPU at 1296x968 (make bench part dam-view); "
            "null gives every object its own factor."
        ),
    )
    encode_threads: int = Field(
        default=2,
        ge=1,
        description=(
            "Threads per worker encoding request images while earlier requests are in flight (the PNG encoder "
            "releases the GIL); give the describe workers as many CPUs (resources.describe.num_cpus)."
        ),
    )


class ModelsConfig(_Config):
    """The real models, by role; a role left out cannot be used with `adapters: real`."""

    detector: DetectorModelConfig | None = Field(default=None, description="YOLOE ONNX export (sparse proposals).")
    segmentor: SegmentorModelConfig | None = Field(default=None, description="SAM encoder + decoder (dense).")
    captioner: CaptionerEndpointConfig | None = Field(default=None, description="DescribeAnything server.")
    condenser: EndpointConfig | None = Field(default=None, description="Qwen3 on vLLM.")
    judge: EndpointConfig | None = Field(default=None, description="Qwen3-VL on vLLM.")
    pools: EndpointConfig | None = Field(default=None, description="Synonyms and hard negatives; default: condenser.")


class StageResources(_Config):
    propose: Resources = Field(default_factory=Resources, description="Workers of the propose stage.")
    anchor: Resources = Field(default_factory=Resources, description="Workers of the anchor stage.")
    describe: Resources = Field(default_factory=Resources, description="Workers of the describe stage.")
    judge: Resources = Field(default_factory=Resources, description="Workers of the judge stage.")
    pools: Resources = Field(default_factory=Resources, description="Workers of the pools stage.")
    annotate: Resources = Field(default_factory=Resources, description="Workers that assemble the annotations table.")
    fuse: list[Literal["anchor", "describe", "judge", "pools", "annotate"]] = Field(
        default_factory=list,
        description="Stages that run in the workers of the stage before them instead of in workers of their own, "
        "each shard through one stage after the other (e.g. [anchor, judge, pools, annotate]: two worker pools "
        "instead of six). Fused stages that need pixels share one decode of each image (describe and "
        "judge), and a run starts fewer Ray actors. A fused stage's own resources are not used: leave them "
        "unset, and size the pool it joins for both stages' work.",
    )

    @model_validator(mode="after")
    def _threads_and_fusion_only_where_safe(self) -> StageResources:
        # describe and judge keep no state between shards; the others (e.g. pools' label cache) are not
        # checked for two shards at once, so they run one at a time.
        for name in ("propose", "anchor", "pools", "annotate"):
            if getattr(self, name).shards_in_flight != 1:
                raise ValueError(
                    f"{name}.shards_in_flight is {getattr(self, name).shards_in_flight}: only describe and judge "
                    "work on several shards at once"
                )
        for name in self.fuse:
            if getattr(self, name) != Resources():
                raise ValueError(
                    f"{name} is fused into the workers of {self.pool_of(name)}, so its own resources are not used: "
                    f"remove resources.{name}, or {name} from resources.fuse"
                )
            if name in ("pools", "annotate") and self.pool(name).shards_in_flight != 1:
                raise ValueError(
                    f"{name} is fused into {self.pool_of(name)}, whose workers take several shards at once: "
                    f"{name} works on one shard at a time"
                )
        return self

    def pool_of(self, stage: str) -> str:
        """The stage whose workers run `stage`: the nearest stage before it that is not fused (itself if it is
        not fused)."""
        order = [name for name in type(self).model_fields if name != "fuse"]  # the stages, in pipeline order
        i = order.index(stage)
        while order[i] in self.fuse:
            i -= 1
        return order[i]

    def pool(self, stage: str) -> Resources:
        """The resources of the workers that run `stage` (those of `pool_of(stage)`)."""
        return getattr(self, self.pool_of(stage))


class RunConfig(_Config):
    dataset: str = Field(description="Dataset name (see `oval datasets`).")
    root: str = Field(description="Dataset root folder.")
    run_dir: str = Field(description="Run directory (local path or s3://...).")
    proposer: Literal["sparse", "dense"] = Field(default="sparse", description="Proposal source.")
    limit: int | None = Field(
        default=None, ge=1, le=MAX_FRAMES, description="Label only the first N frames (at most 10^12)."
    )
    frame_step: int = Field(default=1, ge=1, description="Keep every N-th frame of each scene.")
    min_travel: float | None = Field(
        default=None, gt=0, description="Keep a frame only after the camera moved this far (pose units, metres)."
    )
    exclude: list[str] = Field(
        default_factory=list, description="Files listing scenes (ids or fnmatch patterns) never to label."
    )
    allow_outside_root: bool = Field(
        default=False,
        description="Follow symlinks in the dataset that lead outside its root (refused by default).",
    )
    exclude_defaults: bool = Field(
        default=True, description="Also exclude the evaluation scenes OVAL ships or finds in the dataset root."
    )
    shard_size: int = Field(default=32, ge=1, description="Frames per shard (the unit of work, commit and resume).")
    seed: int = Field(default=0, description="Run seed; all randomness derives from it and record ids.")
    ray_address: str | None = Field(default=None, description="Ray cluster address; None starts a local instance.")
    max_failed_fraction: float = Field(
        default=0.05,
        ge=0,
        le=1,
        description="Exit non-zero when a stage failed more than this share of its records (images for propose, "
        "objects for the stages after it).",
    )
    propose: ProposeConfig = Field(default_factory=ProposeConfig, description="Propose stage.")
    anchor: AnchorConfig = Field(default_factory=AnchorConfig, description="Anchor stage.")
    describe: DescribeConfig = Field(default_factory=DescribeConfig, description="Describe stage.")
    judge: JudgeConfig = Field(default_factory=JudgeConfig, description="Judge stage.")
    pools: PoolsConfig = Field(default_factory=PoolsConfig, description="Pools stage.")
    adapters: Literal["fake", "real"] = Field(
        default="fake", description="fake: deterministic CPU fakes; real: the models in `models`."
    )
    models: ModelsConfig = Field(default_factory=ModelsConfig, description="Real models (adapters: real).")
    fake: FakeConfig = Field(default_factory=FakeConfig, description="Fake adapters.")
    retry: RetryConfig = Field(default_factory=RetryConfig, description="Retries of transient model failures.")
    resources: StageResources = Field(default_factory=StageResources, description="Ray resources per stage.")


# The recipe of a mixture (paper: section "Training tasks", appendix "Training configuration").
class MixConfig(_Config):
    seed: int = Field(default=0, description="Mixture seed; every random choice derives from it and the image id.")
    add_share: float = Field(default=0.7, ge=0, le=1, description="Share of ADD examples (the rest are EDIT-REMOVE).")
    add_partial_share: float = Field(
        default=0.5, ge=0, le=1, description="Share of ADD examples with a partial map as context (else empty)."
    )
    partial_crop_share: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="Share of partial contexts made by a spatial crop (else a random subsample).",
    )
    noop_share: float = Field(
        default=0.4, ge=0, le=1, description="Share of EDIT-REMOVE examples that are no-ops with an empty target."
    )
    force_corruption: bool = Field(
        default=True,
        description=(
            "A corrupted EDIT-REMOVE example whose per-object draws corrupt nothing gets one object corrupted "
            "anyway (else it is a no-op in disguise). This raises the per-object corruption rate above q: "
            "`oval mix stats` shows the rate it implies, E[n*q + (1-q)^n] per object. false: such an example "
            "becomes a no-op."
        ),
    )
    q_min: float = Field(
        default=0.05, ge=0, le=1, description="Per-object corruption probability q ~ U[q_min, q_max]."
    )
    q_max: float = Field(default=0.20, ge=0, le=1, description="Upper end of the per-example corruption probability.")
    jitter: float = Field(
        default=0.01, ge=0, le=1, description="No-op jitter of kept objects, at most this share of the frame."
    )
    edit_displacement: tuple[float, float] = Field(
        default=(0.015, 0.10), description="Displacement range of a position edit, as shares of the frame."
    )
    remove_displacement: float = Field(
        default=0.30, gt=0, le=1, description="Smallest displacement of an entry moved so far it must be removed."
    )
    descriptions: bool = Field(default=True, description="Ablation: include short descriptions in the map.")
    order: Literal["spatial", "random"] = Field(
        default="spatial", description="Ablation: serialize the map in spatial order or in random order."
    )
    quantize: int | None = Field(
        default=None, ge=2, description="Ablation: coordinates as integers 0..quantize-1 instead of 0-1000."
    )
    add_only: bool = Field(default=False, description="Ablation: ADD examples only.")
    weighting: Literal["default", "sqrt", "uniform"] = Field(
        default="default", description="Dataset weighting: proportional, square-root, or uniform."
    )
    upsample_cap: float = Field(
        default=3.0,
        ge=1,
        description="Most times an image of a small dataset is repeated by sqrt or uniform weighting.",
    )
    objects_per_shard: int = Field(
        default=8192,
        ge=1,
        description="Annotation rows per mixture shard: consecutive annotations shards of a run are built "
        "together until they hold this many, so a task and a commit are paid per thousands of examples, not per "
        "32 images. Only the file layout depends on it, never an example.",
    )

    @model_validator(mode="after")
    def _ranges(self) -> MixConfig:
        lo, hi = self.edit_displacement
        if not (self.q_min <= self.q_max and self.jitter < lo <= hi < self.remove_displacement):
            raise ValueError(
                "need q_min <= q_max and jitter < edit_displacement[0] <= edit_displacement[1] < remove_displacement "
                "(the perturbation ranges must be disjoint)"
            )
        return self


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


class _NoAliasLoader(yaml.SafeLoader):
    """YAML without anchors and aliases: a config never needs them, and nested aliases expand exponentially
    (a "billion laughs" file of a few hundred bytes exhausts memory)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.MarkedYAMLError(
                problem=f"aliases (*{event.anchor}) are not allowed in OVAL config files",
                problem_mark=event.start_mark,
            )
        return super().compose_node(parent, index)


def _unreadable(exc: Exception) -> str:
    """Why a config file could not be read, on one line: where in the file, then what (PyYAML's own text is
    several lines, with a caret under a copy of the line and `<unicode string>` for the file's name)."""
    if isinstance(exc, yaml.MarkedYAMLError) and exc.problem_mark is not None:
        mark = exc.problem_mark
        context = f" ({exc.context})" if exc.context else ""
        return f"line {mark.line + 1}, column {mark.column + 1}: {exc.problem}{context}"
    if isinstance(exc, json.JSONDecodeError):
        return f"line {exc.lineno}, column {exc.colno}: {exc.msg}"
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror.lower()
    return str(exc)


def load_config_file(path: str) -> dict[str, Any]:
    """A YAML or JSON config file as a dict; a clear error names the file."""
    try:
        size = os.path.getsize(path)
        if size > MAX_CONFIG_BYTES:
            raise ValueError(f"{size} bytes; a config file may hold at most {MAX_CONFIG_BYTES}")
        with open(path, encoding="utf-8") as f:
            text = f.read()
        data = json.loads(text) if path.endswith(".json") else yaml.load(text, Loader=_NoAliasLoader)  # noqa: S506
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot read config: {_unreadable(exc)}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a config file must hold a mapping, got {type(data).__name__}")
    return data


ConfigT = TypeVar("ConfigT", bound=BaseModel)


def validate_run_config(values: dict[str, Any], source: str, flags: set[str] = frozenset()) -> RunConfig:
    """`RunConfig` from `values`; a ValueError names where each wrong value came from (the command-line flag,
    or `source`, the config file) and what was wrong, instead of pydantic's dump."""
    return validate_config(RunConfig, values, source, flags)


def validate_config(
    model: type[ConfigT], values: dict[str, Any], source: str, flags: set[str] = frozenset()
) -> ConfigT:
    """`model` (a config model) from `values`, with `validate_run_config`'s one-line errors."""
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        parts = []
        for e in exc.errors():
            key = str(e["loc"][0]) if e["loc"] else ""
            if key in flags and len(e["loc"]) == 1:
                parts.append(_explain(e, f"--{key.replace('_', '-')}", model))
            else:
                parts.append(f"{source}: {_explain(e, root=model)}")
        raise ValueError("invalid config: " + "; ".join(parts)) from None


def _explain(error: Any, where: str | None = None, root: type[BaseModel] | None = None) -> str:
    """One pydantic error as 'key.path: what is wrong (got X)', with a "did you mean" for a misspelt key or
    choice (keys looked up from `root`, the config model validated; RunConfig by default)."""
    import difflib

    loc = [str(p) for p in error["loc"]]
    where = where or ".".join(loc) or "config"
    if error["type"] == "extra_forbidden":
        model: Any = root or RunConfig
        for part in loc[:-1]:  # the model that owns the misspelt key
            field = model.model_fields.get(part)
            model = field.annotation if field and isinstance(field.annotation, type) else None
            if model is None or not issubclass(model, BaseModel):
                break
        known = list(model.model_fields) if isinstance(model, type) and issubclass(model, BaseModel) else []
        guess = difflib.get_close_matches(loc[-1], known, n=1)
        return f"{where}: unknown key" + (f"; did you mean {'.'.join([*loc[:-1], guess[0]])!r}?" if guess else "")
    if error["type"] == "literal_error":
        allowed = [v.strip(" '") for v in error["ctx"]["expected"].replace(" or ", ", ").split(",")]
        guess = difflib.get_close_matches(str(error["input"]), allowed, n=1)
        hint = f"; did you mean {guess[0]!r}?" if guess else ""
        return f"{where}: {error['input']!r} is not one of {', '.join(allowed)}{hint}"
    if error["type"] == "missing":  # its input is the whole section around the key: not worth a screenful
        return f"{where}: missing (a required key)"
    if error["type"] == "value_error" and isinstance(error["input"], dict):  # a rule across a section's keys
        return f"{where}: {error['msg'].removeprefix('Value error, ')}"
    return f"{where}: {error['msg']} (got {error['input']!r})"


def _path_list(values: dict[str, Any], key: str, source: str) -> list[str]:
    """A list-of-paths key: a list of strings, never a string split into characters or a number."""
    value = values.get(key) or []
    if not isinstance(value, list) or not all(isinstance(p, str) for p in value):
        raise ValueError(f"invalid config: {source}: {key}: must be a list of file paths, got {value!r}")
    return value


def build_config(cli_values: dict[str, Any], config_file: str | None = None) -> RunConfig:
    """File values first, then the explicit command-line values on top."""
    values = load_config_file(config_file) if config_file else {}
    source = config_file or "config"
    flags = {k for k, v in cli_values.items() if v is not None}
    values = _merge(values, {k: v for k, v in cli_values.items() if v is not None})
    # Resolved once here, so every Ray worker sees the same absolute locations whatever its working directory.
    for key in ("root", "run_dir"):
        if isinstance(values.get(key), str) and values[key] and "://" not in values[key]:
            values[key] = os.path.abspath(values[key])
    values["exclude"] = [os.path.abspath(p) for p in _path_list(values, "exclude", source)]
    return validate_run_config(values, source, flags)


def overlay_config(base: dict[str, Any], config_file: str | None) -> RunConfig:
    """A stored config (a run's run.json) with a config file's values on top, e.g. for `oval resume`."""
    values = _merge(base, load_config_file(config_file)) if config_file else base
    _path_list(values, "exclude", config_file or "run.json")
    return validate_run_config(values, config_file or "run.json")


def load_models_config(path: str) -> dict[str, Any]:
    """A models config file (YAML or JSON, `ModelsConfig` keys); model paths relative to the file's folder."""
    data = load_config_file(path)
    base = os.path.dirname(os.path.abspath(path))
    for role in ("detector", "segmentor"):
        entry = data.get(role)
        if isinstance(entry, dict):
            for key in ("path", "encoder", "decoder"):
                if isinstance(entry.get(key), str) and not os.path.isabs(entry[key]) and "://" not in entry[key]:
                    entry[key] = os.path.normpath(os.path.join(base, entry[key]))
    try:
        ModelsConfig.model_validate(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    return data
