"""Deterministic generation of the embedded demo dataset: synthetic indoor-like scenes with ground truth.

Layout written under ROOT (default data/demo):
    images/<scene>/<frame>.png       640x480 RGB
    ground_truth.parquet             one row per visible instance (image_path, instance, category, colour,
                                     description, mask_rle, bbox, area); for evaluation and golden sets only
    dataset.json                     generator version, seed, image count (checked before reuse)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from oval.catalog import CATEGORIES, COLOURS, FLOOR, WALL, Category
from oval.ids import rng_for
from oval.masks import bbox, encode_rle

GENERATOR_VERSION = 2
WIDTH, HEIGHT = 640, 480
FRAMES_PER_SCENE = 10
MIN_VISIBLE_AREA = 60
DEFAULT_IMAGES = 300


@dataclass
class _Instance:
    category: Category
    colour: str
    box: tuple[int, int, int, int]  # x, y, w, h


def _draw(canvas: np.ndarray, ids: np.ndarray, inst_id: int, inst: _Instance, rng: np.random.Generator) -> None:
    x, y, w, h = inst.box
    rgb = COLOURS[inst.colour]
    shape = inst.category.shape

    def fill_rect(x0: int, y0: int, x1: int, y1: int, colour: tuple[int, int, int] = rgb) -> None:
        cv2.rectangle(canvas, (x0, y0), (x1, y1), colour, -1)
        cv2.rectangle(ids, (x0, y0), (x1, y1), inst_id, -1)

    if shape == "rect":
        fill_rect(x, y, x + w, y + h)
        _parts(canvas, inst, rng)
    elif shape == "circle":
        r = max(2, min(w, h) // 2)
        cv2.circle(canvas, (x + w // 2, y + h // 2), r, rgb, -1)
        cv2.circle(ids, (x + w // 2, y + h // 2), r, inst_id, -1)
    elif shape == "ellipse":
        axes = (max(2, w // 2), max(2, h // 2))
        cv2.ellipse(canvas, (x + w // 2, y + h // 2), axes, 0, 0, 360, rgb, -1)
        cv2.ellipse(ids, (x + w // 2, y + h // 2), axes, 0, 0, 360, inst_id, -1)
    elif shape == "chair":  # backrest plus seat plus legs: one object, non-convex
        fill_rect(x, y, x + w // 4, y + h)
        fill_rect(x, y + h // 2, x + w, y + h // 2 + h // 8)
        fill_rect(x + w - w // 6, y + h // 2, x + w, y + h)
    elif shape == "table":
        fill_rect(x, y, x + w, y + h // 4)
        fill_rect(x + w // 10, y, x + w // 10 + max(3, w // 14), y + h)
        fill_rect(x + w - w // 10 - max(3, w // 14), y, x + w - w // 10, y + h)
    elif shape == "plant":  # green foliage over a brown pot: a dense segmentor sees two parts
        pot_h = h // 3
        fill_rect(x + w // 4, y + h - pot_h, x + 3 * w // 4, y + h, COLOURS["brown"])
        r = max(3, min(w, h - pot_h) // 2)
        cv2.circle(canvas, (x + w // 2, y + r), r, rgb, -1)
        cv2.circle(ids, (x + w // 2, y + r), r, inst_id, -1)
    elif shape == "lamp":  # shade over a thin dark pole
        shade_h = h // 3
        pts = np.array([[x + w // 4, y], [x + 3 * w // 4, y], [x + w, y + shade_h], [x, y + shade_h]], np.int32)
        cv2.fillPoly(canvas, [pts], rgb)
        cv2.fillPoly(ids, [pts], inst_id)
        cx = x + w // 2
        fill_rect(cx - max(1, w // 12), y + shade_h, cx + max(1, w // 12), y + h, COLOURS["black"])
    elif shape == "window":
        fill_rect(x, y, x + w, y + h, COLOURS["white"])
        fill_rect(x + 4, y + 4, x + w - 4, y + h - 4, rgb)
    elif shape == "frame":
        fill_rect(x, y, x + w, y + h)
        inner = tuple(int(c) for c in rng.choice([COLOURS["orange"], COLOURS["teal"], COLOURS["beige"]]))
        fill_rect(x + max(3, w // 8), y + max(3, h // 8), x + w - max(3, w // 8), y + h - max(3, h // 8), inner)
    elif shape == "clock":
        r = max(4, min(w, h) // 2)
        c = (x + w // 2, y + h // 2)
        cv2.circle(canvas, c, r, COLOURS["black"], -1)
        cv2.circle(canvas, c, max(2, r - 3), rgb, -1)
        cv2.circle(ids, c, r, inst_id, -1)
    else:
        raise ValueError(f"unknown shape {shape}")


def _shade(rgb: tuple[int, int, int], delta: int) -> tuple[int, int, int]:
    return tuple(int(np.clip(c + delta, 0, 255)) for c in rgb)  # type: ignore[return-value]


def _parts(canvas: np.ndarray, inst: _Instance, rng: np.random.Generator) -> None:
    """Shaded parts (cushions, drawers, doors) and small dark handles: same named colour, so a colour
    detector sees one object, but a region-growing segmentor sees the parts, as SAM over-segments."""
    x, y, w, h = inst.box
    rgb = COLOURS[inst.colour]
    name = inst.category.name
    dark = COLOURS["black"] if inst.colour not in ("black", "navy") else COLOURS["gray"]
    if name == "sofa":
        n = int(rng.integers(2, 4))
        for k in range(n):
            x0 = x + 4 + k * (w - 8) // n
            cv2.rectangle(canvas, (x0 + 2, y + 3), (x0 + (w - 8) // n - 2, y + h // 2), _shade(rgb, 22), -1)
    elif name in ("cabinet", "refrigerator", "door"):
        n = 1 if name == "door" else int(rng.integers(2, 4))
        for k in range(n):
            y0 = y + 3 + k * (h - 6) // n
            cv2.rectangle(canvas, (x + 3, y0 + 2), (x + w - 3, y0 + (h - 6) // n - 2), _shade(rgb, -18), -1)
            hx, hy = x + w - max(6, w // 6), y0 + (h - 6) // (2 * n)
            cv2.rectangle(canvas, (hx, hy - 3), (hx + 3, hy + 3), dark, -1)
    elif name in ("television", "laptop"):
        cv2.rectangle(canvas, (x + 3, y + 3), (x + w - 3, y + h - 3), _shade(rgb, 30), -1)
    elif name == "suitcase":
        cv2.rectangle(canvas, (x + w // 3, y - max(3, h // 10)), (x + 2 * w // 3, y), dark, 2)


def _size(cat: Category, rng: np.random.Generator) -> tuple[int, int]:
    h = int(rng.uniform(*cat.height) * HEIGHT)
    w = max(4, int(h / rng.uniform(*cat.aspect)))
    return min(w, WIDTH - 4), max(4, h)


def _scene_instances(rng: np.random.Generator, horizon: int) -> list[_Instance]:
    floor_cats = [c for c in CATEGORIES if c.zone == "floor"]
    wall_cats = [c for c in CATEGORIES if c.zone == "wall"]
    surface_cats = [c for c in CATEGORIES if c.zone == "surface"]
    out: list[_Instance] = []

    for cat in rng.choice(wall_cats, size=int(rng.integers(1, 4)), replace=False):
        w, h = _size(cat, rng)
        y_max = max(5, horizon - h - 2) if cat.name != "door" else max(5, horizon - int(0.6 * h))
        y = int(rng.integers(5, y_max + 1)) if cat.name != "door" else horizon - h + int(0.05 * HEIGHT)
        out.append(_Instance(cat, str(rng.choice(cat.colours)), (int(rng.integers(2, WIDTH - w - 2)), y, w, h)))

    floor_items = []
    for cat in rng.choice(floor_cats, size=int(rng.integers(2, 6)), replace=True):
        w, h = _size(cat, rng)
        bottom = int(rng.integers(horizon + 5, HEIGHT - 2))
        floor_items.append(
            _Instance(cat, str(rng.choice(cat.colours)), (int(rng.integers(2, WIDTH - w - 2)), bottom - h, w, h))
        )
    rugs = [i for i in floor_items if i.category.name == "rug"]
    others = sorted((i for i in floor_items if i.category.name != "rug"), key=lambda i: i.box[1] + i.box[3])
    out.extend(rugs)
    for item in others:  # back to front, so nearer furniture occludes farther
        out.append(item)
        if item.category.name in ("table", "cabinet", "box", "refrigerator") and rng.random() < 0.85:
            top_x, top_y, top_w, _ = item.box
            for cat in rng.choice(surface_cats, size=int(rng.integers(1, 4)), replace=False):
                w, h = _size(cat, rng)
                if w >= top_w:
                    continue
                x = top_x + int(rng.integers(0, top_w - w + 1))
                out.append(_Instance(cat, str(rng.choice(cat.colours)), (x, max(0, top_y - h), w, h)))
    return out


def _describe_gt(inst: _Instance, area: int) -> str:
    size = "large" if area > 0.06 * WIDTH * HEIGHT else "small" if area < 0.005 * WIDTH * HEIGHT else "medium-sized"
    return f"a {size} {inst.colour} {inst.category.name}"


def generate_image(index: int, seed: int = 0) -> tuple[str, np.ndarray, list[dict]]:
    """One demo image and its ground-truth instances; a pure function of (index, seed)."""
    scene = index // FRAMES_PER_SCENE
    scene_rng = rng_for("demo-scene", seed, scene)
    wall_colour = str(scene_rng.choice(WALL.colours))
    floor_colour = str(scene_rng.choice(FLOOR.colours))
    rng = rng_for("demo-image", seed, index)
    horizon = int(HEIGHT * rng.uniform(0.5, 0.65))

    canvas = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    ids = np.zeros((HEIGHT, WIDTH), np.int32)
    # Lighting gradients: a fixed-range region grower splits them into bands, as SAM splits lit surfaces.
    wall_ramp = np.linspace(-32, 32, horizon)[:, None, None]
    floor_ramp = np.linspace(-28, 28, HEIGHT - horizon)[:, None, None]
    canvas[:horizon] = np.clip(np.array(COLOURS[wall_colour]) + wall_ramp, 0, 255)
    canvas[horizon:] = np.clip(np.array(COLOURS[floor_colour]) + floor_ramp, 0, 255)
    ids[:horizon] = 1
    ids[horizon:] = 2
    instances = [
        _Instance(WALL, wall_colour, (0, 0, WIDTH, horizon)),
        _Instance(FLOOR, floor_colour, (0, horizon, WIDTH, HEIGHT - horizon)),
    ]
    for inst in _scene_instances(rng, horizon):
        instances.append(inst)
        _draw(canvas, ids, len(instances), inst, rng)

    for _ in range(int(rng.integers(6, 16))):  # fine-grained clutter: specks a judge should reject
        cw, ch = int(rng.integers(5, 16)), int(rng.integers(5, 16))
        cx, cy = int(rng.integers(0, WIDTH - cw)), int(rng.integers(0, HEIGHT - ch))
        colour = str(rng.choice(list(COLOURS)))
        cv2.rectangle(canvas, (cx, cy), (cx + cw, cy + ch), COLOURS[colour], -1)
        ids[cy : cy + ch + 1, cx : cx + cw + 1] = 0  # clutter is no instance: marking it correct is a mistake

    noise = rng.normal(0.0, 3.0, canvas.shape)
    image = np.clip(canvas.astype(np.float64) + noise, 0, 255).astype(np.uint8)

    rel_path = f"images/scene{scene:03d}/{index % FRAMES_PER_SCENE:05d}.png"
    rows = []
    for k, inst in enumerate(instances, start=1):
        mask = ids == k
        area = int(mask.sum())
        if area < MIN_VISIBLE_AREA:
            continue
        x, y, w, h = bbox(mask)
        rows.append(
            {
                "image_path": rel_path,
                "scene": f"scene{scene:03d}",
                "instance": k,
                "category": inst.category.name,
                "colour": inst.colour,
                "description": _describe_gt(inst, area),
                "mask_rle": encode_rle(mask),
                "bbox_x": x,
                "bbox_y": y,
                "bbox_w": w,
                "bbox_h": h,
                "area": area,
            }
        )
    return rel_path, image, rows


def ensure_demo_dataset(root: str, num_images: int | None = None, seed: int = 0) -> str:
    """Generate the demo dataset under `root` unless an identical one is already there.

    With `num_images` None, an existing demo of any size is kept (tests make small ones), and a missing one
    gets the default size.
    """
    stamp_path = os.path.join(root, "dataset.json")
    existing = None
    if os.path.exists(stamp_path):
        with open(stamp_path) as f:
            existing = json.load(f)
    if num_images is None:
        num_images = existing["num_images"] if existing else DEFAULT_IMAGES
    stamp = {"generator_version": GENERATOR_VERSION, "num_images": num_images, "seed": seed}
    if existing == stamp:
        return root
    gt_rows: list[dict] = []
    for index in range(num_images):
        rel_path, image, rows = generate_image(index, seed)
        path = os.path.join(root, rel_path)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError(f"could not encode {rel_path}")
        with open(path, "wb") as f:
            f.write(png.tobytes())
        gt_rows.extend(rows)
    pq.write_table(pa.Table.from_pylist(gt_rows), os.path.join(root, "ground_truth.parquet"))
    with open(stamp_path, "w") as f:  # written last: a half-generated folder is regenerated
        json.dump(stamp, f)
    return root
