"""`oval report view`: one self-contained HTML page to review a run's labels (no server, no internet).

Sample images (or one, `--image`) with every object drawn: its mask's box and its anchor (accepted:
green dot, rejected: red cross, skipped: amber ring) with its number in white on a dark outline, always
inside the picture. Filters by verdict, label, dataset and proposer hide what does not match; a click on an
image opens it large, and the cross or Esc closes it where the reviewer was. An objects-per-image
histogram and the accept rate per dataset, with axes and counts.

Everything a model wrote is untrusted text, so all of it goes through `html.escape`; images are embedded
as base64 JPEG data URLs. The page's one inline script (the filters) is allowed by its sha256 in the
Content-Security-Policy, which forbids every other script and every fetch.
"""

from __future__ import annotations

import base64
import hashlib
import html
import os
from collections import defaultdict
from typing import Any

import cv2
import numpy as np
import pyarrow.compute as pc

from oval.imaging import ImageDecodeError, read_image
from oval.reports.db import report_connection
from oval.reports.golden import pixel_of
from oval.reports.runs import ReportError, failed_images, run_meta, table_files
from oval.reports.sample import frame_locations, images_per_count, objects_per_image, ranked, rows_of, values_of

CARD_WIDTH = 480  # shown in the grid
PICTURE_WIDTH = 960  # encoded, so the enlarged view stays sharp
STYLE = """
body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1500px}
h1{font-size:20px} h2{font-size:17px;margin-top:28px}
.partial{background:#fff3cd;border:1px solid #e0b000;padding:8px 12px}
.filters{position:sticky;top:0;background:#f6f7f9;border:1px solid #ddd;padding:8px 12px;z-index:5}
.filters label{margin-right:14px;font-size:13px;white-space:nowrap}
.grid{display:flex;flex-wrap:wrap;gap:18px;margin-top:12px}
.card{border:1px solid #ddd;border-radius:6px;padding:8px;width:480px;background:#fff;scroll-margin-top:64px}
.card svg.pic{width:100%;height:auto;display:block;cursor:zoom-in}
.card ol{font-size:12px;margin:6px 0 0 22px;padding:0}
.card .close{display:none;float:right;font-size:22px;text-decoration:none}
.card:target{position:fixed;inset:2%;width:auto;z-index:10;overflow:auto;box-shadow:0 0 0 100vmax rgba(0,0,0,.55)}
.card:target .close{display:inline}
.card:target svg.pic{cursor:default}
.box{display:none}
body.boxes .box,.card:target .box{display:inline}
.hidden{display:none!important}
.accept{color:#157a2c}.reject{color:#b3261e}.skip{color:#8a6d00}
.meta{color:#666;font-size:12px}
"""
SCRIPT = """
const $ = (s) => document.querySelector(s);
function apply() {
  const verdict = $('#f-verdict').value, dataset = $('#f-dataset').value, proposer = $('#f-proposer').value;
  const label = $('#f-label').value.trim().toLowerCase();
  let objects = 0, images = 0;
  document.querySelectorAll('.card[data-dataset]').forEach((card) => {
    const cardOk = (!dataset || card.dataset.dataset === dataset) && (!proposer || card.dataset.proposer === proposer);
    let shown = 0;
    card.querySelectorAll('.obj').forEach((o) => {
      const ok = cardOk && (!verdict || o.dataset.verdict === verdict) && (!label || o.dataset.label.includes(label));
      o.classList.toggle('hidden', !ok);
      if (ok && o.tagName === 'LI') shown += 1;
    });
    card.classList.toggle('hidden', shown === 0);
    objects += shown; images += shown > 0 ? 1 : 0;
  });
  $('#f-count').textContent = objects + ' objects on ' + images + ' images shown';
  document.body.classList.toggle('boxes', $('#f-boxes').checked);
}
document.querySelectorAll('.filters select, .filters input').forEach((e) => e.addEventListener('input', apply));
apply();
// An image opens large by its #img-ID link, so a link can point at it. Closing it (the cross or Esc) puts the
// page back where it was when it was opened here, and goes back in history; opened from a link, the page keeps
// its card in view. A fragment change alone would scroll, and closing by `#` would leave the top of the page.
let back = null;
document.querySelectorAll('.card > a[href^="#img-"]').forEach((a) => a.addEventListener('click', () => {
  if (back === null) back = scrollY;
}));
window.addEventListener('hashchange', () => {
  if (back !== null) scrollTo(0, back);
  if (!$('.card:target')) back = null;
});
function closeImage(event) {
  const card = $('.card:target');
  if (!card) return;
  event.preventDefault();
  if (back !== null) {
    history.back();
  } else {
    location.hash = '';
    card.scrollIntoView({block: 'start'});
  }
}
document.querySelectorAll('.card a.close').forEach((a) => a.addEventListener('click', closeImage));
document.addEventListener('keydown', (e) => { if (e.key === 'Escape') closeImage(e); });
"""
SCRIPT_HASH = base64.b64encode(hashlib.sha256(SCRIPT.encode()).digest()).decode()
COLOURS = {"accept": "#1db954", "reject": "#e53935", "skip": "#f9a825"}


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _picture(image: np.ndarray) -> tuple[str, float]:
    scale = min(1.0, PICTURE_WIDTH / image.shape[1])
    size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA) if scale < 1 else image
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 82])
    if not ok:
        raise ReportError("could not encode a picture")
    return "data:image/jpeg;base64," + base64.b64encode(jpeg.tobytes()).decode(), scale


def number_position(x: float, y: float, w: float, h: float, size: float = 12) -> tuple[float, float]:
    """Where an anchor's number goes: up and right of the point, moved inside the picture near an edge."""
    nx, ny = x + 8, y - 6
    if nx + 2 * size > w:
        nx = x - 8 - 2 * size
    if ny - size < 0:
        ny = y + 6 + size
    return max(1.0, min(nx, w - 2 * size)), max(size, min(ny, h - 2))


def _object(o: dict[str, Any], number: int, scale: float, w: float, h: float) -> str:
    x = (pixel_of(o["anchor_x"], o["width"]) + 0.5) * scale
    y = (pixel_of(o["anchor_y"], o["height"]) + 0.5) * scale
    colour = COLOURS.get(o["verdict"], "#f9a825")
    bx0, by0 = o["box_x0"] * o["width"] / 1000 * scale, o["box_y0"] * o["height"] / 1000 * scale
    bx1, by1 = o["box_x1"] * o["width"] / 1000 * scale, o["box_y1"] * o["height"] / 1000 * scale
    box = (
        f'<rect class="box" x="{bx0:.1f}" y="{by0:.1f}" width="{bx1 - bx0:.1f}" height="{by1 - by0:.1f}" '
        f'fill="none" stroke="{colour}" stroke-width="2"/>'
    )
    if o["verdict"] == "accept":
        shape = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6" fill="{colour}" stroke="#fff" stroke-width="1.5"/>'
    elif o["verdict"] == "reject":
        d = 5
        cross = f"M{x - d:.1f},{y - d:.1f}L{x + d:.1f},{y + d:.1f}M{x - d:.1f},{y + d:.1f}L{x + d:.1f},{y - d:.1f}"
        shape = (
            f'<path d="{cross}" stroke="#fff" stroke-width="5"/><path d="{cross}" stroke="{colour}" stroke-width="3"/>'
        )
    else:
        shape = f'<circle cx="{x:.1f}" cy="{y:.1f}" r="6" fill="none" stroke="{colour}" stroke-width="2.5"/>'
    nx, ny = number_position(x, y, w, h)
    text = (
        f'<text x="{nx:.1f}" y="{ny:.1f}" font-size="13" font-weight="bold" fill="#fff" stroke="#000" '
        f'stroke-width="3.5" paint-order="stroke">{number}</text>'
    )
    tip = f"<title>{number}. {esc(o['label'])} ({esc(o['verdict'])}): {esc(o['reason'])}</title>"
    return f'<g class="obj" {_data(o)}>{tip}{box}{shape}{text}</g>'


def _data(o: dict[str, Any]) -> str:
    return f'data-verdict="{esc(o["verdict"])}" data-label="{esc(str(o["label"]).lower())}"'


def _ticks(top: int, count: int = 5) -> list[int]:
    step = max(1, int(np.ceil(top / count)))
    return list(range(0, top + 1, step))


def _histogram(bins: list[int]) -> str:
    """Images per object count (`bins[n]`: images with n objects), both axes labelled, each bar's count on
    hover."""
    if not any(bins):
        return "<p>no objects</p>"
    top = len(bins) - 1
    left, bottom, width, height = 46, 36, 640, 200
    plot_w, plot_h = width - left - 10, height - bottom - 10
    bar = plot_w / len(bins)
    peak = max(max(bins), 1)
    parts = []
    for i, n in enumerate(bins):
        bh = n / peak * plot_h
        parts.append(
            f'<rect x="{left + i * bar:.1f}" y="{10 + plot_h - bh:.1f}" width="{max(bar - 1, 1):.1f}" '
            f'height="{bh:.1f}" fill="#4a78c2"><title>{i} objects: {n} images</title></rect>'
        )
    for t in _ticks(top):
        x = left + (t + 0.5) * bar
        parts.append(f'<text x="{x:.1f}" y="{10 + plot_h + 14}" font-size="11" text-anchor="middle">{t}</text>')
    for t in _ticks(peak, 4):
        y = 10 + plot_h - t / peak * plot_h
        parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" font-size="11" text-anchor="end">{t}</text>')
        parts.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{y:.1f}" y2="{y:.1f}" stroke="#ddd"/>')
    parts.append(f'<line x1="{left}" x2="{left}" y1="10" y2="{10 + plot_h}" stroke="#444"/>')
    parts.append(f'<line x1="{left}" x2="{left + plot_w}" y1="{10 + plot_h}" y2="{10 + plot_h}" stroke="#444"/>')
    parts.append(
        f'<text x="{left + plot_w / 2:.0f}" y="{height - 4}" font-size="12" text-anchor="middle">'
        "objects per image</text>"
    )
    parts.append(
        f'<text x="12" y="{10 + plot_h / 2:.0f}" font-size="12" text-anchor="middle" '
        f'transform="rotate(-90 12 {10 + plot_h / 2:.0f})">images</text>'
    )
    return f'<svg width="{width}" height="{height}" role="img">{"".join(parts)}</svg>'


def _accept_bars(rates: list[tuple[str, float, int]]) -> str:
    height = 26 * len(rates) + 30
    rows = "".join(
        f'<text x="0" y="{26 * i + 18}" font-size="12">{esc(name)}</text>'
        f'<rect x="160" y="{26 * i + 6}" width="{rate * 400:.1f}" height="16" fill="#1db954"/>'
        f'<text x="{165 + rate * 400:.1f}" y="{26 * i + 18}" font-size="12">{rate:.1%} of {n} objects</text>'
        for i, (name, rate, n) in enumerate(rates)
    )
    y = 26 * len(rates) + 6
    axis = f'<line x1="160" x2="560" y1="{y}" y2="{y}" stroke="#444"/>' + "".join(
        f'<text x="{160 + f * 400}" y="{y + 14}" font-size="11" text-anchor="middle">{f:.0%}</text>'
        for f in (0, 0.25, 0.5, 0.75, 1.0)
    )
    return f'<svg width="720" height="{height}" role="img">{rows}{axis}</svg>'


def _select(name: str, label: str, values: list[str]) -> str:
    options = "".join(f'<option value="{esc(v)}">{esc(v)}</option>' for v in values)
    return f'<label>{label} <select id="f-{name}"><option value="">all</option>{options}</select></label>'


def _card(image_id: str, objs: list[dict[str, Any]], root: str, inside: tuple[int, int] | None = None) -> str:
    """One image's card; `inside` is its frame's (offset, length) in a container file such as a .sens."""
    first = objs[0]
    try:
        picture, scale = _picture(read_image(root, first["image_path"], *(inside or (None, None))))
    except ImageDecodeError as exc:
        return f'<div class="card"><p class="reject">{esc(exc)}</p></div>'
    w, h = round(first["width"] * scale), round(first["height"] * scale)
    drawn = "".join(_object(o, n, scale, w, h) for n, o in enumerate(objs, start=1))
    items = "".join(
        f'<li class="obj" value="{n}" {_data(o)}><b>{esc(o["label"])}</b> '
        f'<span class="{esc(o["verdict"])}">{esc(o["verdict"])}</span>: {esc(o["reason"])}'
        f'<br><span class="meta">{esc(o["description"])} · {esc(o["proposer"])}</span></li>'
        for n, o in enumerate(objs, start=1)
    )
    anchor = f"img-{esc(image_id)}"
    return (
        f'<div class="card" id="{anchor}" data-dataset="{esc(first["dataset"])}" '
        f'data-proposer="{esc(first["proposer"])}">'
        f'<a class="close" href="#" title="close">×</a>'
        f'<div class="meta">{esc(first["image_path"])} · {esc(first["dataset"])} · {len(objs)} objects · '
        f"id {esc(image_id)}</div>"
        f'<a href="#{anchor}"><svg class="pic" viewBox="0 0 {w} {h}" width="{CARD_WIDTH}">'
        f'<image href="{picture}" width="{w}" height="{h}"/>{drawn}</svg></a><ol>{items}</ol></div>'
    )


def view_report(
    run_dir: str, images: int = 24, seed: int = 0, banner: str | None = None, image_id: str | None = None
) -> str:
    """The HTML page as a string: `images` sampled images, or only `image_id`."""
    from oval.interchange.objects import dataset_root

    meta = run_meta(run_dir)
    root = dataset_root(run_dir)  # names a folder that is not a run, or a run with no root recorded
    con = report_connection(run_dir, root)
    files = table_files(run_dir, "annotations")
    # Only the sampled images' rows reach Python: a run at the paper's scale has 10.7 M objects.
    per_image = objects_per_image(con, files)
    frame_files = table_files(run_dir, "frames", with_table="annotations")
    frames = con.execute("SELECT count(*) FROM read_parquet(?)", [frame_files]).fetchone()[0]
    failed = failed_images(run_dir)
    # An image that failed (undecodable, or its proposer's call failed) has no objects, but it is not an image
    # with none: the histogram counts only the images that were labelled.
    bins = images_per_count(per_image, max(0, frames - failed - per_image.num_rows))
    by_dataset = con.execute(
        "SELECT dataset, count(*) FILTER (WHERE verdict = 'accept'), count(*) FROM read_parquet(?, "
        "union_by_name = true) GROUP BY 1 ORDER BY 1",
        [files],
    ).fetchall()
    rates = [(str(d), a / n, int(n)) for d, a, n in by_dataset]
    total, accepted = sum(n for _, _, n in by_dataset), sum(a for _, a, _ in by_dataset)
    ids = per_image.column("image_id")
    if image_id is not None:
        if not pc.any(pc.equal(ids, image_id)).as_py():
            raise ReportError(f"--image {image_id}: no object of {run_dir} is on that image")
        sample = [image_id]
    else:
        sample = ranked(values_of(ids.chunks), "view", seed, images)
    columns = (
        "image_id, image_path, dataset, proposer, width, height, anchor_x, anchor_y, box_x0, box_y0, box_x1, "
        "box_y1, label, description, verdict, reason"
    ).split(", ")
    shown = rows_of(con, files, columns, sample, order="image_id, anchor_y, anchor_x, object_id")
    by_image: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for o in shown:
        by_image[o["image_id"]].append(o)
    inside = frame_locations(con, frame_files, sample)
    cards = "".join(_card(i, by_image[i], root, inside.get(i)) for i in sample)
    config = meta.get("config", {})
    share = accepted / total if total else 0.0
    failed_note = f" ({failed} failed, left out of the plots)" if failed else ""
    csp = f"default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'sha256-{SCRIPT_HASH}'"
    filters = (
        '<div class="filters">'
        + _select("verdict", "verdict", ["accept", "reject", "skip"])
        + _select("dataset", "dataset", sorted({o["dataset"] for o in shown}))
        + _select("proposer", "proposer", sorted({o["proposer"] for o in shown}))
        + '<label>label contains <input id="f-label" type="search" size="16"></label>'
        + '<label><input id="f-boxes" type="checkbox"> boxes</label>'
        + '<span id="f-count" class="meta"></span></div>'
    )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{csp}">
<title>OVAL run {esc(os.path.basename(run_dir.rstrip("/")))}</title><style>{STYLE}</style></head><body>
<h1>OVAL run {esc(run_dir)}</h1>
{f'<p class="partial"><strong>{esc(banner)}</strong></p>' if banner else ""}
<p>{esc(config.get("dataset", "?"))}, {esc(config.get("proposer", "?"))} proposals:
{frames} images{failed_note}, {total} objects, {accepted} accepted ({share:.1%}).
Green dot: accepted; red cross: rejected; amber ring: skipped. Hover a marker for its reason; click an
image to open it large, Esc to close it.</p>
<h2>Objects per image</h2>{_histogram(bins)}
<h2>Accept rate by dataset</h2>{_accept_bars(rates)}
<h2>{len(sample)} {"image" if len(sample) == 1 else "sample images"}</h2>
{filters}<div class="grid">{cards}</div>
<script>{SCRIPT}</script>
</body></html>
"""


def write_view(
    run_dir: str,
    out: str | None = None,
    images: int = 24,
    seed: int = 0,
    banner: str | None = None,
    image_id: str | None = None,
) -> str:
    from oval.reports.agreement import write_output

    path = out or os.path.join(run_dir, "reports", "view.html")
    folder, name = os.path.split(path) if "://" not in path else path.rsplit("/", 1)
    write_output(folder or ".", name, view_report(run_dir, images, seed, banner, image_id).encode("utf-8"))
    return path


__all__ = ["esc", "number_position", "view_report", "write_view"]
