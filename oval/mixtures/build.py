"""Building training examples from images' pseudo-labels: a pure function of (objects, recipe, seed).

ADD: the accepted objects are the map; the context is empty, a spatial crop of it, or a random subsample,
and the target is every accepted object not in the context. EDIT-REMOVE: the accepted objects are the clean
map; each object is corrupted independently with probability q ~ U[q_min, q_max] drawn per example
(never one decision for the whole image); the target is the sparse set of edits and removals that restores
the map. Perturbations use disjoint displacement ranges (jitter < edit < removal), and the map is sorted
after corruptions are inserted, so list position tells nothing.

The build is columnar: a source shard's objects stay an Arrow table, every example's draws come at once
from counter-based streams (`oval.mixtures.draws`), and the maps, answers and nested columns are assembled
by numpy and Arrow kernels. Python runs only per corrupted object (a few percent of them), where a new
position or a fitting wrong label is searched for.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from oval.config import MixConfig
from oval.ids import stable_hash
from oval.mixtures.draws import Draws, example_key, uniforms
from oval.mixtures.serialize import concat, join_lists, json_strings
from oval.schemas.arrow import arrow_schema
from oval.schemas.mixture import ExampleRow

BUILD_VERSION = 5  # bump when the examples built from the same inputs change; it enters the fingerprint
EDIT_KINDS = ("label", "position")
REMOVE_KINDS = ("far", "duplicate", "hallucination")
SUBTASK_KINDS = {"edit": EDIT_KINDS, "remove": REMOVE_KINDS, "mixed": EDIT_KINDS + REMOVE_KINDS}
# The annotations columns an example is built from (the judge's reasons, scores and sizes are never read).
OBJECT_COLUMNS = (
    "object_id",
    "image_id",
    "image_path",
    "dataset",
    "proposer",
    "anchor_x",
    "anchor_y",
    "box_x0",
    "box_y0",
    "box_x1",
    "box_y1",
    "label",
    "description",
    "verdict",
    "hard_negatives",
    "synonyms",
    "distractors",
)
POOLS = ("hard_negatives", "synonyms", "distractors")

# Streams of an example's key (oval.mixtures.draws); per-object Python draws use _OBJECT + the object's index.
_TASK, _PARTIAL, _CROP, _CROP_W, _CROP_H, _CROP_X, _CROP_Y, _SUB_K, _SUB_KEY = range(1, 10)
_NOOP, _SUBTASK, _Q, _CHOSEN, _FORCED, _KIND, _JITTER_R, _JITTER_A, _ORDER = range(10, 19)
_OBJECT = 1 << 16
_JITTER_TRIES = 16

ACTIONS = ("keep", "edit", "remove")
CORRUPTIONS = ("none", "label", "position", "far", "duplicate", "hallucination")
_KEEP, _EDIT, _REMOVE = range(3)
_NONE, _LABEL, _POSITION, _FAR, _DUPLICATE, _HALLUCINATION = range(6)
_SUBTASKS = ("edit", "remove", "mixed")
# Row s: the corruption codes sub-task s draws from (padded with none); _KIND_SIZES[s]: how many there are.
_KIND_SIZES = np.array([len(SUBTASK_KINDS[s]) for s in _SUBTASKS])
_KIND_TABLE = np.array(
    [[CORRUPTIONS.index(k) for k in SUBTASK_KINDS[s]] + [0] * (5 - len(SUBTASK_KINDS[s])) for s in _SUBTASKS]
)

_SCHEMA = arrow_schema(ExampleRow)


def instructions(cfg: MixConfig) -> tuple[str, str]:
    """The ADD and EDIT-REMOVE instructions, naming only the fields and coordinate range the map uses."""
    span = "0-1000" if cfg.quantize is None else f"0-{cfg.quantize - 1}"
    desc = ', "desc"' if cfg.descriptions else ""
    add = (
        f"Add every object visible in the image that is not in the scene map (points are x, y in {span}). "
        f'Answer with a JSON list of {{"op": "add", "label"{desc}, "point": [x, y]}}; answer [] if nothing is missing.'
    )
    fix = (
        f"Some entries of the scene map may be wrong (points are x, y in {span}). Answer with a JSON list of the "
        'operations that fix it: {"op": "edit", "id", "label"?, "point"?: [x, y]} or {"op": "remove", "id"}. '
        "Entries you do not mention are kept; answer [] if the map is right."
    )
    return add, fix


def dequantize(v: int, quantize: int | None) -> float:
    return float(v) if quantize is None else v * 1000 / (quantize - 1)


def _clip(v: float) -> int:
    return int(min(1000, max(0, round(v))))


def _displace(x: int, y: int, lo: float, hi: float, draws: Draws) -> tuple[int, int, float]:
    """A point at a distance in [lo, hi] (0-1000 units) from (x, y), inside the frame."""
    for _ in range(64):
        angle = draws.uniform(0, 2 * math.pi)
        dx, dy = math.cos(angle), math.sin(angle)
        room = min(
            (1000 - x) / dx if dx > 1e-9 else (x / -dx if dx < -1e-9 else math.inf),
            (1000 - y) / dy if dy > 1e-9 else (y / -dy if dy < -1e-9 else math.inf),
        )
        if room >= lo:
            d = draws.uniform(lo, min(hi, room))
            nx, ny = _clip(x + d * dx), _clip(y + d * dy)
            dist = math.hypot(nx - x, ny - y)
            if lo <= dist <= hi or (hi == lo and abs(dist - lo) < 1):
                return nx, ny, dist
    return x, y, 0.0  # unreachable for the default ranges: some direction always has 500 units of room


def _jitter(x: int, y: int, limit: float, draws: Draws) -> tuple[int, int, float]:
    """A point uniform in the disc of radius `limit` around (x, y), after rounding still inside it."""
    for _ in range(_JITTER_TRIES):
        r = limit * math.sqrt(draws.random())
        angle = draws.uniform(0, 2 * math.pi)
        nx, ny = _clip(x + r * math.cos(angle)), _clip(y + r * math.sin(angle))
        d = math.hypot(nx - x, ny - y)
        if d <= limit:
            return nx, ny, d
    return x, y, 0.0


def _jitter_many(
    x: np.ndarray, y: np.ndarray, limit: float, keys: np.ndarray, index: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_jitter` for many points at once, try t of point i drawn at index `index[i] * tries + t`."""
    nx, ny, d = x.copy(), y.copy(), np.zeros(len(x))
    todo = np.arange(len(x))
    for attempt in range(_JITTER_TRIES):
        if not todo.size:
            break
        at = index[todo].astype(np.uint64) * np.uint64(_JITTER_TRIES) + np.uint64(attempt)
        r = limit * np.sqrt(uniforms(keys[todo], _JITTER_R, at))
        angle = 2 * math.pi * uniforms(keys[todo], _JITTER_A, at)
        cx = np.clip(np.rint(x[todo] + r * np.cos(angle)), 0, 1000).astype(np.int64)
        cy = np.clip(np.rint(y[todo] + r * np.sin(angle)), 0, 1000).astype(np.int64)
        dist = np.hypot(cx - x[todo], cy - y[todo])
        ok = dist <= limit
        nx[todo[ok]], ny[todo[ok]], d[todo[ok]] = cx[ok], cy[ok], dist[ok]
        todo = todo[~ok]
    return nx, ny, d


def label_descriptions(objects: list[dict[str, Any]]) -> dict[str, list[str]]:
    """label -> the distinct descriptions accepted objects with that label have, sorted (for determinism)."""
    found: dict[str, set[str]] = {}
    for o in objects:
        if o["verdict"] == "accept" and o.get("description"):
            found.setdefault(o["label"], set()).add(o["description"])
    return {label: sorted(d) for label, d in found.items()}


def _wrong_label(o: Mapping[str, Any], draws: Draws) -> str | None:
    valid = {o["label"], *o["synonyms"]}
    candidates = [c for c in [*o["hard_negatives"], *o["distractors"]] if c not in valid]
    return str(candidates[draws.integers(len(candidates))]) if candidates else None


def _wrong_annotation(
    o: Mapping[str, Any], draws: Draws, descriptions: Mapping[str, list[str]] | _GroupDescriptions
) -> tuple[str, str] | None:
    """A wrong label with a description that fits it (one a real object of that label has), so the text
    alone never undoes the edit: the clean description would still name the right object."""
    valid = {o["label"], *o["synonyms"]}
    wrong = [c for c in [*o["hard_negatives"], *o["distractors"]] if c not in valid]
    candidates = [c for c in dict.fromkeys(wrong) if any(d != o["description"] for d in descriptions.get(c, []))]
    if not candidates:
        return None
    label = str(candidates[draws.integers(len(candidates))])
    fitting = [d for d in descriptions[label] if d != o["description"]]
    return label, fitting[draws.integers(len(fitting))]


def _q(v: np.ndarray, cfg: MixConfig) -> np.ndarray:
    return v if cfg.quantize is None else np.rint(v * (cfg.quantize - 1) / 1000).astype(np.int64)


def _text(v: np.ndarray) -> pa.Array:
    return pc.cast(pa.array(v, pa.int64()), pa.string())


def _point(x: np.ndarray, y: np.ndarray, cfg: MixConfig) -> pa.Array:
    return concat('"point":[', _text(_q(x, cfg)), ",", _text(_q(y, cfg)), "]")


def _offsets(ex: np.ndarray, examples: int) -> np.ndarray:
    """Offsets of the rows of each example, for rows sorted by example."""
    return np.concatenate([[0], np.cumsum(np.bincount(ex, minlength=examples))])


def _struct(model_field: str, arrays: dict[str, Any], offsets: np.ndarray) -> pa.Array:
    """A list<struct> column of the ExampleRow schema from its fields' values, rows split at `offsets`."""
    struct_type = _SCHEMA.field(model_field).type.value_type
    fields = list(struct_type)
    values = pa.StructArray.from_arrays([pa.array(arrays[f.name], f.type) for f in fields], fields=fields)
    return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), values)


def _string_source(column: pa.ChunkedArray | pa.Array, extra: list[str]) -> pa.Array:
    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    return pa.concat_arrays([column.cast(pa.string()), pa.array(extra, pa.string())])


def _pool(objects: pa.Table, name: str) -> pa.Array:
    """A list<string> pool column, null entries (and a missing column) as empty lists."""
    if name not in objects.column_names:
        return pa.array([[]] * objects.num_rows, pa.list_(pa.string()))
    column = objects.column(name).combine_chunks().cast(pa.list_(pa.string()))
    if column.null_count:
        column = pc.if_else(pc.is_null(column), pa.scalar([], pa.list_(pa.string())), column)
    return column


class _Rows:
    """The few per-object fields Python needs for a corruption, read from the table only when asked."""

    def __init__(self, objects: pa.Table, pools: dict[str, pa.Array]) -> None:
        self.objects, self.pools, self.cache = objects, pools, {}

    def __getitem__(self, row: int) -> dict[str, Any]:
        if row not in self.cache:
            o = {name: self.objects.column(name)[row].as_py() for name in ("label", "description")}
            o.update({name: self.pools[name][row].as_py() or [] for name in POOLS})
            self.cache[row] = o
        return self.cache[row]


class _Descriptions:
    """label -> the distinct descriptions of the accepted objects of a row's group (its source shard), sorted.

    Only a label edit needs them, and it asks for a few candidate labels, so the accepted rows are sorted
    once by (group, label, description) in Arrow and a label's descriptions are sliced out when asked."""

    def __init__(self, objects: pa.Table, accept: np.ndarray, groups: np.ndarray | None) -> None:
        self.objects, self.accept, self.groups = objects, accept, groups
        self.keys: np.ndarray | None = None
        self.texts: pa.Array | None = None
        self.label_code: dict[str, int] = {}
        self.known: dict[tuple[int, str], list[str]] = {}

    def _sort(self) -> None:
        texts = self.objects.column("description").combine_chunks()
        labels = self.objects.column("label").combine_chunks()
        keep = pc.and_(pc.fill_null(pc.not_equal(texts, ""), False), pc.is_valid(labels))
        rows = pa.array(np.flatnonzero(self.accept & keep.to_numpy(zero_copy_only=False)))
        encoded = pc.dictionary_encode(labels.take(rows))
        self.label_code = {label: code for code, label in enumerate(encoded.dictionary.to_pylist())}
        group = np.zeros(len(rows), np.int64) if self.groups is None else self.groups[rows.to_numpy()].astype(np.int64)
        key = group * len(self.label_code) + encoded.indices.to_numpy(zero_copy_only=False)
        # Arrow orders strings by their UTF-8 bytes, which is Python's order (by code point).
        table = pa.table({"key": key, "text": texts.take(rows)}).sort_by([("key", "ascending"), ("text", "ascending")])
        keys, sorted_texts = table.column("key").to_numpy(), table.column("text").combine_chunks()
        if len(keys) > 1:  # drop repeats of a (group, label, description)
            repeat = (keys[1:] == keys[:-1]) & pc.equal(sorted_texts[1:], sorted_texts[:-1]).to_numpy(
                zero_copy_only=False
            )
            first = np.concatenate([[True], ~repeat])
            keys, sorted_texts = keys[first], sorted_texts.filter(pa.array(first))
        self.keys, self.texts = keys, sorted_texts

    def of(self, row: int) -> _GroupDescriptions:
        return _GroupDescriptions(self, 0 if self.groups is None else int(self.groups[row]))

    def lookup(self, group: int, label: str) -> list[str]:
        if (group, label) not in self.known:
            if self.keys is None:
                self._sort()
            code = self.label_code.get(label)
            found: list[str] = []
            if code is not None:
                key = group * len(self.label_code) + code
                lo, hi = np.searchsorted(self.keys, [key, key + 1])
                found = self.texts.slice(int(lo), int(hi - lo)).to_pylist()
            self.known[(group, label)] = found
        return self.known[(group, label)]


class _GroupDescriptions:
    """The `label -> descriptions` mapping of one group, as `_wrong_annotation` reads it."""

    def __init__(self, source: _Descriptions, group: int) -> None:
        self.source, self.group = source, group

    def get(self, label: str, default: list[str]) -> list[str]:
        return self.source.lookup(self.group, label) or default

    def __getitem__(self, label: str) -> list[str]:
        return self.source.lookup(self.group, label)


def build_examples(
    objects: pa.Table,
    images: Sequence[Mapping[str, Any]],
    cfg: MixConfig,
    descriptions: dict[str, list[str]] | None = None,
    groups: np.ndarray | None = None,
) -> pa.Table:
    """The examples (an `ExampleRow` table) of `images`, built from `objects` (annotations rows, at least the
    `OBJECT_COLUMNS` other than ids and paths), in image order and then repeat order.

    Each image is a mapping with image_id, dataset, run, image_path and repeats (the repeat numbers to build,
    e.g. range(2)); an image without an accepted object gives no example. `descriptions` (label ->
    descriptions, `label_descriptions` of the source shard) supplies the descriptions that fit a wrong label;
    by default those of the accepted objects of the same group: `groups` numbers each row's source shard
    (default: all one), so that shards built together give the examples each gives alone."""
    n = objects.num_rows
    encoded = pc.dictionary_encode(objects.column("image_id").combine_chunks())
    code = encoded.indices.to_numpy(zero_copy_only=False).astype(np.int64)
    where = {iid: c for c, iid in enumerate(encoded.dictionary.to_pylist())}
    codes = len(where)
    verdict = objects.column("verdict")
    accept = pc.equal(verdict, "accept").to_numpy(zero_copy_only=False)
    reject = pc.equal(verdict, "reject").to_numpy(zero_copy_only=False)

    def grouped(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows = np.flatnonzero(mask)
        rows = rows[np.argsort(code[rows], kind="stable")]
        count = np.bincount(code[rows], minlength=codes)
        return rows, count, np.cumsum(count) - count

    acc_rows, acc_count, acc_start = grouped(accept)
    rej_rows, rej_count, rej_start = grouped(reject)
    proposer = objects.column("proposer")

    # One example per (image with an accepted object, repeat).
    ex_code, keys, meta = [], [], []
    for image in images:
        c = where.get(image["image_id"])
        if c is None or not acc_count[c]:
            continue
        # Keyed by proposer too: a sparse and a dense run of the same image give independent examples.
        source = proposer[int(acc_rows[acc_start[c]])].as_py()
        for k in image["repeats"]:
            ex_code.append(c)
            keys.append(example_key(cfg.seed, source, image["image_id"], k))
            meta.append((stable_hash("example", cfg.seed, source, image["image_id"], k), image))
    examples = len(ex_code)
    if not examples:
        return _SCHEMA.empty_table()
    ex_code_a = np.array(ex_code, np.int64)
    key = np.array(keys, np.uint64)
    n_acc = acc_count[ex_code_a]

    # Per-example draws.
    add = np.full(examples, True) if cfg.add_only else uniforms(key, _TASK) < cfg.add_share
    partial = add & (n_acc >= 2) & (uniforms(key, _PARTIAL) < cfg.add_partial_share)
    crop = partial & (uniforms(key, _CROP) < cfg.partial_crop_share)
    w, h = 300 + 400 * uniforms(key, _CROP_W), 300 + 400 * uniforms(key, _CROP_H)
    x0, y0 = uniforms(key, _CROP_X) * (1000 - w), uniforms(key, _CROP_Y) * (1000 - h)
    k_sub = np.clip(1 + np.floor(uniforms(key, _SUB_K) * (n_acc - 1)), 1, np.maximum(n_acc - 1, 1))
    noop = ~add & (uniforms(key, _NOOP) < cfg.noop_share)
    subtask = np.minimum(np.floor(uniforms(key, _SUBTASK) * 3), 2).astype(np.int64)
    q = cfg.q_min + uniforms(key, _Q) * (cfg.q_max - cfg.q_min)

    # Per (example, accepted object), in the image's object order.
    ex_off = np.concatenate([[0], np.cumsum(n_acc)])
    total = int(ex_off[-1])
    eo_ex = np.repeat(np.arange(examples), n_acc)
    j = np.arange(total) - ex_off[eo_ex]
    eo_row = acc_rows[acc_start[ex_code_a][eo_ex] + j]
    eo_key = key[eo_ex]
    anchor_x = objects.column("anchor_x").to_numpy().astype(np.int64)
    anchor_y = objects.column("anchor_y").to_numpy().astype(np.int64)
    ax, ay = anchor_x[eo_row], anchor_y[eo_row]

    # ADD's partial maps: a crop that holds something but not everything, else a random subsample of k.
    in_crop = (ax >= x0[eo_ex]) & (ax <= (x0 + w)[eo_ex]) & (ay >= y0[eo_ex]) & (ay <= (y0 + h)[eo_ex])
    in_crop_count = np.bincount(eo_ex, weights=in_crop, minlength=examples)
    crop &= (in_crop_count > 0) & (in_crop_count < n_acc)
    subsample = partial & ~crop
    order = np.lexsort((uniforms(eo_key, _SUB_KEY, j), eo_ex))
    rank = np.empty(total, np.int64)
    rank[order] = np.arange(total) - ex_off[eo_ex[order]]
    in_context = (crop[eo_ex] & in_crop) | (subsample[eo_ex] & (rank < k_sub[eo_ex]))

    # EDIT-REMOVE: each object corrupted with probability q; forcing or a no-op when none drew.
    live = ~add & ~noop
    chosen = live[eo_ex] & (uniforms(eo_key, _CHOSEN, j) < q[eo_ex])
    drawn = np.bincount(eo_ex, weights=chosen, minlength=examples).astype(np.int64)
    none_drawn = live & (drawn == 0)
    forced = none_drawn if cfg.force_corruption else np.zeros(examples, bool)
    if cfg.force_corruption:
        pick = np.minimum(np.floor(uniforms(key, _FORCED) * n_acc), n_acc - 1).astype(np.int64)
        chosen[(ex_off[:-1] + pick)[forced]] = True
    else:
        noop |= none_drawn
        live &= ~none_drawn
    kinds = np.full(total, _NONE)
    picked = np.flatnonzero(chosen)
    if picked.size:
        sub = subtask[eo_ex[picked]]
        sizes = _KIND_SIZES[sub]
        which = np.minimum(np.floor(uniforms(eo_key[picked], _KIND, j[picked]) * sizes), sizes - 1).astype(np.int64)
        kinds[picked] = _KIND_TABLE[sub, which]

    # Entries of the map: ADD's context objects, and every accepted object of an EDIT-REMOVE example.
    base = in_context | ~add[eo_ex]
    b_eo = np.flatnonzero(base)
    b_of_eo = np.cumsum(base) - 1
    b_ex, b_row = eo_ex[b_eo], eo_row[b_eo]
    bx, by = ax[b_eo].copy(), ay[b_eo].copy()
    bd = np.zeros(len(b_eo))
    fix = ~add[b_ex]
    if fix.any():
        bx[fix], by[fix], bd[fix] = _jitter_many(
            ax[b_eo][fix], ay[b_eo][fix], cfg.jitter * 1000, eo_key[b_eo][fix], j[b_eo][fix]
        )
    b_action = np.full(len(b_eo), _KEEP)
    b_corruption = np.full(len(b_eo), _NONE)
    b_label = b_row.copy()  # an index into the label / description sources: the object's row, or n + extra
    b_desc = b_row.copy()
    extra_text: list[str] = []

    def text(s: str) -> int:
        extra_text.append(s)
        return n + len(extra_text) - 1

    # Inserted entries (duplicates, hallucinations): example, order key, label/desc source, clean label source,
    # x, y, displacement, clean x, clean y, synonyms row (n: none), paired base entry (-1: none), corruption.
    ins: list[tuple[int, int, int, int, int, int, int, float, int, int, int, int]] = []
    rows = _Rows(objects, {name: _pool(objects, name) for name in POOLS}) if picked.size else None
    fitting = _Descriptions(objects, accept, groups) if descriptions is None else None
    lo, hi = (v * 1000 for v in cfg.edit_displacement)
    far = cfg.remove_displacement * 1000
    ghosts: dict[int, list[int]] = {}
    for t in np.flatnonzero(kinds != _NONE):
        e, row, b, kind = int(eo_ex[t]), int(eo_row[t]), int(b_of_eo[t]), int(kinds[t])
        draws = Draws(int(eo_key[t]), _OBJECT + int(j[t]))
        o = rows[row]
        x, y = int(ax[t]), int(ay[t])
        if kind == _LABEL:
            wrong = _wrong_annotation(o, draws, descriptions if fitting is None else fitting.of(row))
            if wrong is None:  # every sub-task with label edits also has position edits
                kind = _POSITION
            else:
                b_label[b], b_desc[b] = text(wrong[0]), text(wrong[1])
                b_action[b], b_corruption[b] = _EDIT, _LABEL
                continue
        if kind in (_POSITION, _FAR):
            bx[b], by[b], bd[b] = (
                _displace(x, y, lo, hi, draws) if kind == _POSITION else _displace(x, y, far, 1500, draws)
            )
            b_action[b], b_corruption[b] = (_EDIT, _POSITION) if kind == _POSITION else (_REMOVE, _FAR)
        elif kind == _DUPLICATE:
            dx, dy, dd = _jitter(x, y, cfg.jitter * 1000, draws)
            ins.append((e, 2 * int(j[t]) + 1, row, row, row, dx, dy, dd, x, y, row, b, _DUPLICATE))
        elif kind == _HALLUCINATION:
            if e not in ghosts:  # this image's rejected objects, each used once per example
                c = ex_code[e]
                ghosts[e] = list(rej_rows[rej_start[c] : rej_start[c] + rej_count[c]])
            pool = ghosts[e]
            if pool:  # an object the judge rejected on this image: a realistic hallucination
                g = int(pool.pop(draws.integers(len(pool))))
                gx, gy = int(anchor_x[g]), int(anchor_y[g])
                ins.append((e, 2 * int(j[t]) + 1, g, g, g, gx, gy, 0.0, gx, gy, n, -1, _HALLUCINATION))
            else:
                label = _wrong_label(o, draws) or "object"
                gx, gy = draws.integers(1001), draws.integers(1001)
                name, desc = text(label), text(f"a {label}")
                ins.append((e, 2 * int(j[t]) + 1, name, desc, name, gx, gy, 0.0, gx, gy, n, -1, _HALLUCINATION))

    cols = list(zip(*ins, strict=True)) if ins else [[] for _ in range(13)]
    i_ex, i_order, i_label, i_desc, i_clean, i_x, i_y, i_d, i_cx, i_cy, i_syn, i_pair, i_corr = (
        np.array(c) for c in cols
    )
    nb = len(b_eo)
    e_ex = np.concatenate([b_ex, i_ex]).astype(np.int64)
    e_order = np.concatenate([2 * j[b_eo], i_order]).astype(np.int64)
    e_label = np.concatenate([b_label, i_label]).astype(np.int64)
    e_desc = np.concatenate([b_desc, i_desc]).astype(np.int64)
    e_clean = np.concatenate([b_row, i_clean]).astype(np.int64)
    e_x = np.concatenate([bx, i_x]).astype(np.int64)
    e_y = np.concatenate([by, i_y]).astype(np.int64)
    e_d = np.concatenate([bd, i_d]).astype(np.float64)
    e_cx = np.concatenate([ax[b_eo], i_cx]).astype(np.int64)
    e_cy = np.concatenate([ay[b_eo], i_cy]).astype(np.int64)
    e_syn = np.concatenate([b_row, i_syn]).astype(np.int64)
    e_pair = np.concatenate([np.full(nb, -1), i_pair]).astype(np.int64)
    e_action = np.concatenate([b_action, np.full(len(ins), _REMOVE)]).astype(np.int64)
    e_corr = np.concatenate([b_corruption, i_corr]).astype(np.int64)

    labels = _string_source(objects.column("label"), extra_text)
    texts = _string_source(objects.column("description"), extra_text)
    label_rank = pc.rank(labels, sort_keys="ascending", tiebreaker="dense").to_numpy().astype(np.int64)

    # Sorted after corruption: ids are given after sorting, so neither ids nor positions reveal what was
    # inserted or corrupted. Ties keep the object order (an inserted entry right after its object).
    if cfg.order == "random":
        perm = np.lexsort((uniforms(key[e_ex], _ORDER, e_order), e_ex))
    else:
        perm = np.lexsort((e_order, label_rank[e_label], e_x, e_y, e_ex))
    e_off = _offsets(e_ex, examples)
    s_ex = e_ex[perm]
    ids = np.arange(len(perm)) - e_off[s_ex] + 1
    id_of = np.empty(len(perm), np.int64)
    id_of[perm] = ids
    s_pair = e_pair[perm]
    pair = np.where(s_pair >= 0, id_of[np.maximum(s_pair, 0)], 0)

    synonyms = pa.concat_arrays([_pool(objects, "synonyms"), pa.array([[]], pa.list_(pa.string()))])
    s_label, s_desc, s_clean = (pa.array(v[perm]) for v in (e_label, e_desc, e_clean))
    context = _struct(
        "context",
        {
            "id": ids,
            "label": labels.take(s_label),
            "description": texts.take(s_desc),
            "x": e_x[perm],
            "y": e_y[perm],
            "action": pa.array(ACTIONS).take(pa.array(e_action[perm])),
            "corruption": pa.array(CORRUPTIONS).take(pa.array(e_corr[perm])),
            "clean_label": labels.take(s_clean),
            "clean_x": e_cx[perm],
            "clean_y": e_cy[perm],
            "displacement": np.round(e_d[perm], 3),
            "synonyms": synonyms.take(pa.array(e_syn[perm])),
            "pair": pa.array(pair, pa.int64(), mask=s_pair < 0),
        },
        e_off,
    )
    label_json, text_json = json_strings(labels), json_strings(texts)
    desc_part = [',"desc":', text_json.take(s_desc)] if cfg.descriptions else []
    entry_json = concat(
        '{"id":',
        _text(ids),
        ',"label":',
        label_json.take(s_label),
        *desc_part,
        ",",
        _point(e_x[perm], e_y[perm], cfg),
        "}",
    )
    add_instruction, fix_instruction = instructions(cfg)
    prompt = concat(
        "<image>\nScene map: [",
        join_lists(e_off, entry_json),
        "]\n",
        pc.if_else(pa.array(add), add_instruction, fix_instruction),
    )

    # Targets. ADD: every accepted object not in the context, in spatial order. EDIT-REMOVE: in map order,
    # the removals and the edits back to the clean label or point.
    t_eo = np.flatnonzero(add[eo_ex] & ~in_context)
    t_eo = t_eo[np.lexsort((j[t_eo], label_rank[eo_row[t_eo]], ax[t_eo], ay[t_eo], eo_ex[t_eo]))]
    t_rows = pa.array(eo_row[t_eo])
    s_action, s_corr, s_clean_np = e_action[perm], e_corr[perm], e_clean[perm]
    removal = np.flatnonzero(s_action == _REMOVE)
    relabel = np.flatnonzero(s_corr == _LABEL)
    moved = np.flatnonzero(s_corr == _POSITION)
    s_cx, s_cy = e_cx[perm], e_cy[perm]
    add_desc = [',"desc":', text_json.take(t_rows)] if cfg.descriptions else []
    op_groups = [
        {
            "op": "add",
            "ex": eo_ex[t_eo],
            "seq": np.arange(len(t_eo)),
            "label": labels.take(t_rows),
            "description": texts.take(t_rows),
            "x": ax[t_eo],
            "y": ay[t_eo],
            "json": concat(
                '{"op":"add","label":', label_json.take(t_rows), *add_desc, ",", _point(ax[t_eo], ay[t_eo], cfg), "}"
            ),
        },
        {
            "op": "remove",
            "ex": s_ex[removal],
            "seq": removal,
            "id": ids[removal],
            "json": concat('{"op":"remove","id":', _text(ids[removal]), "}"),
        },
        {
            "op": "edit",
            "ex": s_ex[relabel],
            "seq": relabel,
            "id": ids[relabel],
            "label": labels.take(pa.array(s_clean_np[relabel])),
            "json": concat(
                '{"op":"edit","id":',
                _text(ids[relabel]),
                ',"label":',
                label_json.take(pa.array(s_clean_np[relabel])),
                "}",
            ),
        },
        {
            "op": "edit",
            "ex": s_ex[moved],
            "seq": moved,
            "id": ids[moved],
            "x": s_cx[moved],
            "y": s_cy[moved],
            "json": concat('{"op":"edit","id":', _text(ids[moved]), ",", _point(s_cx[moved], s_cy[moved], cfg), "}"),
        },
    ]
    o_ex = np.concatenate([g["ex"] for g in op_groups]).astype(np.int64)
    o_perm = pa.array(np.lexsort((np.concatenate([g["seq"] for g in op_groups]), o_ex)))
    o_off = _offsets(o_ex, examples)
    target_type = _SCHEMA.field("target").type.value_type
    target = _struct(
        "target",
        {f.name: _group_column(op_groups, f.name, f.type).take(o_perm) for f in target_type},
        o_off,
    )
    answer = concat("[", join_lists(o_off, _group_column(op_groups, "json", pa.string()).take(o_perm)), "]")

    # Truth: the image's accepted objects, marked where ADD gave them in the context.
    eo_rows = pa.array(eo_row)
    truth = _struct(
        "truth",
        {
            "label": labels.take(eo_rows),
            "x": ax,
            "y": ay,
            **{
                b: objects.column(b).to_numpy().astype(np.int64)[eo_row]
                for b in ("box_x0", "box_y0", "box_x1", "box_y1")
            },
            "synonyms": synonyms.take(eo_rows),
            "in_context": in_context,
        },
        ex_off,
    )

    subtasks = np.where(
        add,
        np.where(crop, "crop", np.where(subsample, "subsample", "empty")),
        np.where(noop, "noop", np.array(_SUBTASKS)[subtask]),
    )
    columns = {
        "example_id": [m[0] for m in meta],
        "dataset": [m[1]["dataset"] for m in meta],
        "run": [m[1]["run"] for m in meta],
        "image_id": [m[1]["image_id"] for m in meta],
        "image_path": [m[1]["image_path"] for m in meta],
        "task": np.where(add, "add", "edit_remove"),
        "subtask": subtasks,
        "q": pa.array(q, pa.float64(), mask=~live),
        "forced": forced,
        "drawn": np.where(live, drawn, 0),
        "context": context,
        "target": target,
        "truth": truth,
        "prompt": prompt,
        "answer": answer,
    }
    return pa.Table.from_arrays(
        [
            columns[f.name] if isinstance(columns[f.name], pa.Array) else pa.array(columns[f.name], f.type)
            for f in _SCHEMA
        ],
        schema=_SCHEMA,
    )


def _group_column(groups: list[dict[str, Any]], name: str, arrow_type: pa.DataType) -> pa.Array:
    """One field of the operation groups as one array: a group without the field gives nulls (op: its name)."""
    parts = []
    for g in groups:
        size = len(g["ex"])
        if name == "op":
            parts.append(pa.array([g["op"]] * size, arrow_type))
        elif name not in g:
            parts.append(pa.nulls(size, arrow_type))
        else:
            value = g[name]
            parts.append(value.cast(arrow_type) if isinstance(value, pa.Array) else pa.array(value, arrow_type))
    return pa.concat_arrays(parts)


def _objects_table(image_id: str, objects: list[dict[str, Any]]) -> pa.Table:
    """Annotations rows given as dicts (one image's), as the table `build_examples` reads."""
    ints = ("anchor_x", "anchor_y", "box_x0", "box_y0", "box_x1", "box_y1")
    data: dict[str, pa.Array] = {"image_id": pa.array([image_id] * len(objects), pa.string())}
    data.update({c: pa.array([o[c] for o in objects], pa.int64()) for c in ints})
    for c in ("proposer", "label", "description", "verdict"):
        data[c] = pa.array([o.get(c) for o in objects], pa.string())
    for c in POOLS:
        data[c] = pa.array([list(o.get(c) or []) for o in objects], pa.list_(pa.string()))
    return pa.table(data)


def build_example(
    image: dict[str, Any],
    objects: list[dict[str, Any]],
    cfg: MixConfig,
    repeat: int,
    descriptions: dict[str, list[str]] | None = None,
) -> dict[str, Any] | None:
    """One example (an `ExampleRow` dict) for one image, or None when the image has no accepted object: the
    row `build_examples` gives for this image and repeat (by default with this image's own descriptions)."""
    table = build_examples(
        _objects_table(image["image_id"], objects), [{**image, "repeats": [repeat]}], cfg, descriptions
    )
    return table.to_pylist()[0] if table.num_rows else None


__all__ = [
    "BUILD_VERSION",
    "OBJECT_COLUMNS",
    "build_example",
    "build_examples",
    "dequantize",
    "instructions",
    "label_descriptions",
]
