"""`make bench` part `plan`: planning 1.3 M frames from a manifest on S3."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bench.common import (
    fmt_requests,
    s3_server,
)
from bench.results import PartResults


def run(frames: int = 1_300_000, shard_size: int = 32) -> PartResults:
    """`oval label manifest --plan` on a 1.3M-row manifest on S3: the driver lists the frames, commits the
    40,625 frame shards and plans, in a subprocess whose peak RSS is measured; then the same command again,
    with nothing to commit."""
    results = PartResults("plan")
    import boto3

    server = s3_server()
    try:
        boto3.client("s3").create_bucket(Bucket="plan")
        scenes = np.arange(frames) // 1000
        manifest = pa.table(
            {
                "image_path": [f"scene{k // 1000:05d}/color/{k % 1000:06d}.jpg" for k in range(frames)],
                "scene": [f"scene{s:05d}" for s in scenes],
                "width": pa.array(np.full(frames, 1296), pa.int64()),
                "height": pa.array(np.full(frames, 968), pa.int64()),
            }
        )
        sink = pa.BufferOutputStream()
        pq.write_table(manifest, sink, compression="zstd")
        body = sink.getvalue().to_pybytes()
        boto3.client("s3").put_object(Bucket="plan", Key="manifest.parquet", Body=body)
        cmd = ["label", "manifest", "--root", "s3://plan/manifest.parquet", "--run-dir", "s3://plan/runs/p",
               "--shard-size", str(shard_size), "--plan"]  # fmt: skip
        probe = (
            "import runpy, sys\n"
            f"sys.argv = ['oval', *{cmd!r}]\n"
            "try:\n    runpy.run_module('oval.cli.main', run_name='__main__')\n"
            # VmHWM, not ru_maxrss: a child inherits its parent's RSS at the fork as its ru_maxrss (see
            # bench.common.peak_rss_mib, not imported here so that no import adds to the peak).
            "finally:\n    kib = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM:')][0]\n"
            "    print('peak_mib', int(kib) / 1024, file=sys.stderr)\n"
        )
        runs = []
        for _ in range(2):
            server.reset()
            t = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=3600)
            wall = time.perf_counter() - t
            assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
            rss = float(out.stderr.rsplit("peak_mib", 1)[1].split()[0]) / 1024  # GiB
            runs.append((wall, rss, server.snapshot(), out.stdout.strip().splitlines()[0]))
    finally:
        server.stop()
    (wall, rss, counts, head), (wall2, rss2, counts2, _) = runs
    shards = -(-frames // shard_size)
    results.record(
        f"planning {frames / 1e6:.1f}M frames from a manifest on S3 ({shards:,} frame shards committed), seconds",
        wall,
        "<= 900 s and peak driver RSS <= 2 GiB (2 cores; the driver in a subprocess, moto in the bench process)",
        wall <= 900 and rss <= 2,
        f"peak RSS {rss:.2f} GiB ({rss * 2**30 / frames:.0f} bytes per frame); {fmt_requests(counts)}; manifest "
        f"{len(body) / 2**20:.0f} MiB; `{head}`; the same --plan again: {wall2:.0f} s, {rss2:.2f} GiB, "
        f"{fmt_requests(counts2)}",
    )
    return results
