"""`index.html` of a golden folder: each image's overlay beside the rows a person fills in `golden.csv`.

The overlay stays in view while its rows scroll by (an image brings up to a few dozen objects); on a screen
too narrow for both side by side, the rows go under the overlay, so no column is off the screen.

Self-contained (overlays embedded as data URLs, no script, no fetch), every pseudo-label string escaped.
It shows the rows as they are in the folder, so it is rewritten whenever the golden table is.
"""

from __future__ import annotations

import base64
import os
from collections import defaultdict

from oval.reports.view import esc
from oval.schemas import GoldenRow

STYLE = """
body{font-family:system-ui,sans-serif;margin:24px;color:#222}
section{margin:0 0 28px;border-top:1px solid #ddd;padding-top:10px}
.row{display:flex;gap:18px;align-items:flex-start}
img{width:min(640px,48vw);height:auto;border:1px solid #ccc;position:sticky;top:8px}
@media (max-width:1100px){.row{flex-direction:column}img{position:static;width:100%;max-width:640px}}
table{border-collapse:collapse;font-size:13px}
td,th{border:1px solid #ddd;padding:3px 6px;text-align:left;vertical-align:top}
th{background:#f3f3f3}.meta{color:#666;font-size:12px}
"""
INDEX = "index.html"


def write_golden_index(folder: str, rows: list[GoldenRow]) -> str:
    by_image: dict[str, list[GoldenRow]] = defaultdict(list)
    for row in rows:
        by_image[row.image_id].append(row)
    sections = []
    for image_id, objs in by_image.items():
        overlay = os.path.join(folder, "overlays", f"{image_id}.jpg")
        if os.path.exists(overlay):
            with open(overlay, "rb") as f:
                picture = f'<img alt="overlay" src="data:image/jpeg;base64,{base64.b64encode(f.read()).decode()}">'
        else:
            picture = f'<p class="meta">no overlay at overlays/{esc(image_id)}.jpg</p>'
        lines = "".join(
            f"<tr><td>{r.marker}</td><td>{esc(r.label)}</td><td>{esc(r.description)}</td><td>{esc(r.proposer)}"
            f"</td><td>{esc(r.anchor_method or '')}</td>"
            f"<td>{'' if r.human_correct is None else str(r.human_correct).lower()}</td></tr>"
            for r in sorted(objs, key=lambda r: r.marker)
        )
        sections.append(
            f'<section id="img-{esc(image_id)}"><div class="meta">image {esc(image_id)} · {esc(objs[0].dataset)} · '
            f'{len(objs)} objects · overlays/{esc(image_id)}.jpg</div><div class="row">{picture}<table>'
            "<tr><th>marker</th><th>label (noun phrase)</th><th>description</th><th>proposer</th><th>anchor</th>"
            f"<th>human_correct</th></tr>{lines}</table></div></section>"
        )
    judged = sum(r.human_correct is not None for r in rows)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="default-src 'none'; img-src data:; style-src 'unsafe-inline'">
<title>Golden set {esc(os.path.basename(os.path.abspath(folder)))}</title><style>{STYLE}</style></head><body>
<h1>Golden set: {len(rows)} objects on {len(by_image)} images, {judged} judged</h1>
<p>For each row of golden.csv, find the image and the marker number, and write true in human_correct only if
the point is on one real object, the label (noun phrase) names it and the description fits it; else false.
Leave it empty to skip the object.</p>
{"".join(sections)}
</body></html>
"""
    path = os.path.join(folder, INDEX)
    with open(path + ".tmp", "w", encoding="utf-8") as f:
        f.write(page)
    os.replace(path + ".tmp", path)
    return path


__all__ = ["INDEX", "write_golden_index"]
