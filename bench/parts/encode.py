"""`make bench` part `encode`: the DAM request's PNG, OVAL's encoder against OpenCV's and PIL's."""

from __future__ import annotations

import time

import numpy as np

from bench.results import PartResults


def run(repeats: int = 20) -> PartResults:
    """CPU time to encode DAM's request image (the RGB frame with the object mask as alpha) per object, with
    OVAL's encoder (what the adapter sends: up filter, zlib-ng Huffman only), OpenCV's (level 1, Huffman
    only, average filter: what it sent before) and PIL's level-1 PNG (what it sent first), side by side on
    the same photo-like frames (gradients and sensor noise) at 640x480 and ScanNet's 1296x968."""
    results = PartResults("encode")
    import io

    import cv2
    from PIL import Image

    from oval.adapters.real.png import encode_png

    def pil_png(a: np.ndarray) -> bytes:
        buf = io.BytesIO()
        Image.fromarray(a).save(buf, "PNG", compress_level=1)
        return buf.getvalue()

    def opencv_png(a: np.ndarray) -> bytes:
        flags = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        flags += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_AVG]
        return cv2.imencode(".png", cv2.cvtColor(a, cv2.COLOR_RGBA2BGRA), flags)[1].tobytes()

    rng = np.random.default_rng(0)
    for w, h in ((640, 480), (1296, 968)):
        yy, xx = np.mgrid[0:h, 0:w]
        base = np.dstack([xx * 255 // w, yy * 255 // h, (xx + yy) * 255 // (w + h)])
        frame = np.clip(base + rng.integers(-12, 13, base.shape), 0, 255).astype(np.uint8)
        mask = ((xx - w // 2) ** 2 + (yy - h // 3) ** 2) < (h // 6) ** 2
        rgba = np.dstack([frame, np.where(mask, 255, 0).astype(np.uint8)])
        costs = {}
        for name, encode in (("pil", pil_png), ("opencv", opencv_png), ("oval", encode_png)):
            encode(rgba)
            started = time.process_time()
            for _ in range(repeats):
                size = len(encode(rgba))
            costs[name] = ((time.process_time() - started) / repeats * 1000, size)
        ratio = costs["oval"][0] / costs["pil"][0]

        cost = {name: f"{ms:.1f} ms ({size / 2**20:.2f} MiB)" for name, (ms, size) in costs.items()}

        results.record(
            f"describe request image, {w}x{h}: OVAL's PNG CPU / PIL PNG CPU",
            ratio,
            "<= 0.5 at 1296x968" if w == 1296 else "cost, no target",
            ratio <= 0.5 if w == 1296 else True,
            f"OVAL (up filter, zlib-ng Huffman only) {cost['oval']}, OpenCV (level 1, Huffman only, average filter: "
            f"the encoder before) {cost['opencv']}, PIL level 1 {cost['pil']} per object, CPU time, {repeats} "
            "repeats",
        )
    return results
