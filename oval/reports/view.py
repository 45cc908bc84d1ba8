"""`oval report view`: one self-contained HTML page to look at a run's labels (no server, no internet).

Sample images with their anchors drawn (accepted: green dot, rejected: red cross), every label,
description and reason readable beside them; an objects-per-image histogram and the accept rate per
dataset as inline SVG. Everything a model wrote is untrusted text, so all of it goes through
`html.escape`; images are embedded as base64 JPEG data URLs.
"""

from __future__ import annotations

import base64
import html
import os
from collections import defaultdict
from typing import Any

import cv2
import numpy as np

from oval.ids import stable_hash
from oval.imaging import ImageDecodeError, read_image
from oval.reports.db import report_connection
from oval.reports.golden import pixel_of
from oval.reports.runs import ReportError, run_meta, table_files

THUMB_WIDTH = 480
STYLE = """
body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1500px}
h1{font-size:20px} h2{font-size:17px;margin-top:28px}
.partial{background:#fff3cd;border:1px solid #e0b000;padding:8px 12px}
.grid{display:flex;flex-wrap:wrap;gap:18px}
.card{border:1px solid #ddd;border-radius:6px;padding:8px;width:480px}
.card ol{font-size:12px;margin:6px 0 0 18px;padding:0}
.accept{color:#157a2c}.reject{color:#b3261e}.skip{color:#8a6d00}
.meta{color:#666;font-size:12px}
"""


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _thumbnail(image: np.ndarray) -> tuple[str, float]:
    scale = THUMB_WIDTH / image.shape[1]
    small = cv2.resize(image, (THUMB_WIDTH, max(1, round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 82])
    if not ok:
        raise ReportError("could not encode a thumbnail")
    return "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode(), scale


def _marker(x: float, y: float, verdict: str, number: int, tip: str) -> str:
    title = f"<title>{esc(tip)}</title>"
    if verdict == "accept":
        shape = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6" fill="#1db954" stroke="#fff" stroke-width="1.5"/>'
    elif verdict == "reject":
        d = 5
        cross = f"M{x - d:.1f},{y - d:.1f}L{x + d:.1f},{y + d:.1f}M{x - d:.1f},{y + d:.1f}L{x + d:.1f},{y - d:.1f}"
        shape = f'<path d="{cross}" stroke="#e53935" stroke-width="3"/>'
    else:
        shape = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6" fill="none" stroke="#f9a825" stroke-width="2.5"/>'
    label = (
        f'<text x="{x + 8:.1f}" y="{y - 6:.1f}" font-size="12" fill="#fff" stroke="#000" stroke-width="3" '
        f'paint-order="stroke">{number}</text>'
    )
    return f"<g>{title}{shape}{label}</g>"


def _histogram(counts: list[int]) -> str:
    if not counts:
        return "<p>no objects</p>"
    top = max(counts)
    bins = np.bincount(np.array(counts), minlength=top + 1)
    width, height, bar = 600, 160, 600 / len(bins)
    peak = max(int(bins.max()), 1)
    bars = "".join(
        f'<rect x="{i * bar:.1f}" y="{height - 20 - (n / peak) * (height - 30):.1f}" width="{max(bar - 1, 1):.1f}" '
        f'height="{(n / peak) * (height - 30):.1f}" fill="#4a78c2"><title>{i} objects: {n} images</title></rect>'
        for i, n in enumerate(bins.tolist())
    )
    axis = (
        f'<text x="0" y="{height - 4}" font-size="11">0</text>'
        f'<text x="{width - 20}" y="{height - 4}" font-size="11">{top}</text>'
    )
    return f'<svg width="{width}" height="{height}" role="img">{bars}{axis}</svg>'


def _accept_bars(rates: list[tuple[str, float, int]]) -> str:
    height = 26 * len(rates) + 10
    rows = "".join(
        f'<text x="0" y="{26 * i + 18}" font-size="12">{esc(name)}</text>'
        f'<rect x="160" y="{26 * i + 6}" width="{rate * 400:.1f}" height="16" fill="#1db954"/>'
        f'<text x="{165 + rate * 400:.1f}" y="{26 * i + 18}" font-size="12">{rate:.1%} of {n}</text>'
        for i, (name, rate, n) in enumerate(rates)
    )
    return f'<svg width="680" height="{height}" role="img">{rows}</svg>'


def view_report(run_dir: str, images: int = 24, seed: int = 0, banner: str | None = None) -> str:
    """The HTML page as a string."""
    meta = run_meta(run_dir)
    if not meta:
        raise ReportError(f"{run_dir}: not an OVAL run directory (no run.json); `oval label` makes one")
    root = meta.get("config", {}).get("root")
    if not root:
        raise ReportError(f"{run_dir}/run.json: no dataset root recorded; cannot draw its images")
    con = report_connection(run_dir, root)
    files = table_files(run_dir, "annotations")
    cursor = con.execute(
        "SELECT image_id, image_path, dataset, width, height, anchor_x, anchor_y, label, description, verdict, "
        "reason FROM read_parquet(?, union_by_name = true)",
        [files],
    )
    names = [d[0] for d in cursor.description]
    objects = [dict(zip(names, r, strict=True)) for r in cursor.fetchall()]
    by_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for o in objects:
        by_image[o["image_id"]].append(o)
    frames = con.execute(
        "SELECT count(*) FROM read_parquet(?)", [table_files(run_dir, "frames", with_table="annotations")]
    ).fetchone()[0]
    counts = [len(by_image.get(i, [])) for i in by_image] + [0] * max(0, frames - len(by_image))
    rates = con.execute(
        "SELECT dataset, avg((verdict = 'accept')::INT), count(*) FROM read_parquet(?) GROUP BY 1 ORDER BY 1",
        [files],
    ).fetchall()
    sample = sorted(by_image, key=lambda i: stable_hash("view", seed, i))[:images]
    cards = []
    for image_id in sample:
        objs = by_image[image_id]
        first = objs[0]
        try:
            thumb, scale = _thumbnail(read_image(root, first["image_path"]))
        except ImageDecodeError as exc:
            cards.append(f'<div class="card"><p class="reject">{esc(exc)}</p></div>')
            continue
        w, h = THUMB_WIDTH, round(first["height"] * scale)
        marks, items = [], []
        for number, o in enumerate(objs, start=1):
            x = (pixel_of(o["anchor_x"], o["width"]) + 0.5) * scale
            y = (pixel_of(o["anchor_y"], o["height"]) + 0.5) * scale
            tip = f"{number}. {o['label']} ({o['verdict']}): {o['reason']}"
            marks.append(_marker(x, y, o["verdict"], number, tip))
            items.append(
                f'<li><b>{esc(o["label"])}</b> <span class="{esc(o["verdict"])}">{esc(o["verdict"])}</span>: '
                f'{esc(o["reason"])}<br><span class="meta">{esc(o["description"])}</span></li>'
            )
        cards.append(
            f'<div class="card"><div class="meta">{esc(first["image_path"])}</div>'
            f'<svg width="{w}" height="{h}" viewBox="0 0 {w} {h}"><image href="{thumb}" width="{w}" height="{h}"/>'
            f"{''.join(marks)}</svg><ol>{''.join(items)}</ol></div>"
        )
    accepted = sum(o["verdict"] == "accept" for o in objects)
    config = meta.get("config", {})
    share = accepted / len(objects) if objects else 0.0
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'">
<title>OVAL run {esc(os.path.basename(run_dir.rstrip("/")))}</title><style>{STYLE}</style></head><body>
<h1>OVAL run {esc(run_dir)}</h1>
{f'<p class="partial"><strong>{esc(banner)}</strong></p>' if banner else ""}
<p>{esc(config.get("dataset", "?"))}, {esc(config.get("proposer", "?"))} proposals:
{frames} images, {len(objects)} objects, {accepted} accepted ({share:.1%}).
Green dot: accepted; red cross: rejected;
hover a marker for its reason.</p>
<h2>Objects per image</h2>{_histogram(counts)}
<h2>Accept rate by dataset</h2>{_accept_bars([(d, float(r), int(n)) for d, r, n in rates])}
<h2>{len(sample)} sample images</h2><div class="grid">{"".join(cards)}</div>
</body></html>
"""


def write_view(
    run_dir: str, out: str | None = None, images: int = 24, seed: int = 0, banner: str | None = None
) -> str:
    from oval.reports.agreement import write_output

    path = out or os.path.join(run_dir, "reports", "view.html")
    folder, name = os.path.split(path) if "://" not in path else path.rsplit("/", 1)
    write_output(folder or ".", name, view_report(run_dir, images, seed, banner).encode("utf-8"))
    return path


__all__ = ["esc", "view_report", "write_view"]
