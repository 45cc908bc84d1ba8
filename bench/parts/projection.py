"""`make bench` part `projection`: OVAL's own CPU per stage at ScanNet's frame size, sparse and dense."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from bench.common import (
    TMP,
    photo_frame,
    project,
    timed_label,
    zero_cost_config,
)
from bench.results import PartResults


def run(images: int = 48) -> PartResults:
    """OVAL's own CPU per stage at ScanNet's frame size, sparse and dense, for the projection: photo-like
    1296x968 JPEG frames (as ScanNet's color frames are) read by the folder reader, with the instant fakes
    (the same request encodings as the real adapters). The 640x480 sparse figures come from part overhead."""
    results = PartResults("projection")
    from PIL import Image

    root = TMP / "frames-1296x968"
    if len(list(root.glob("*.jpg"))) != images:
        shutil.rmtree(root, ignore_errors=True)
        root.mkdir(parents=True)
        for i in range(images):
            Image.fromarray(photo_frame(1296, 968, seed=i)).save(root / f"{i:06d}.jpg", quality=90)
    for proposer in ("sparse", "dense"):
        run_dir = TMP / f"projection-{proposer}"
        values = {"dataset": "folder", "root": str(root), "proposer": proposer, "shard_size": 8}
        timed_label(zero_cost_config(values, run_dir))
        results.projection += project(run_dir, "1296x968", proposer)
    _decode_share(results, root)
    return results


def _decode_share(results: PartResults, root: Path) -> None:
    """What decoding each image once per stage that needs pixels (propose, describe, judge) costs, against
    OVAL's own CPU per image at 1296x968 sparse: the most that sharing one decoded image could save."""
    from oval.imaging import read_image
    from oval.stages import STAGES

    paths = sorted(p.name for p in root.glob("*.jpg"))
    read_image(str(root), paths[0])
    started = time.process_time()
    for rel in paths:
        read_image(str(root), rel)
    decode_ms = (time.process_time() - started) / len(paths) * 1000
    rows = {p["stage"]: p for p in results.projection if p["proposer"] == "sparse"}
    per_object = sum(rows[s.name]["cpu_ms_per_unit"] for s in STAGES if rows[s.name]["unit"] == "object")
    objects_per_image = rows["anchor"]["units"] / rows["propose"]["units"]
    per_image = rows["propose"]["cpu_ms_per_unit"] + per_object * objects_per_image
    pixels = [s.name for s in STAGES if s.needs_pixels]
    share = decode_ms * len(pixels) / per_image
    results.record(
        "decoding each 1296x968 frame once per stage that needs pixels: share of OVAL's own CPU per image",
        share,
        "cost, no target",
        True,
        f"{decode_ms:.1f} ms per JPEG frame (read_image, CPU), decoded by {len(pixels)} stages ({', '.join(pixels)}) "
        f"against {per_image:.0f} ms of OVAL's own CPU per image ({objects_per_image:.1f} objects, sparse, from this "
        f"part's run): sharing one decoded image would save at most {decode_ms * (len(pixels) - 1):.0f} ms per "
        f"image. `resources.fuse: [judge]` saves {decode_ms:.0f} of them (the judge takes describe's decode; part "
        "overhead measures it); fusing describe into propose's pool saves the rest, but on a GPU run that pool "
        "is the GPU actors, which would then wait on the captioner",
    )
