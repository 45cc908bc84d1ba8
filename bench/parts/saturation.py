"""`make bench` part `saturation`: a vLLM-like server kept busy by the adapters' streaming requests."""

from __future__ import annotations

import concurrent.futures
import functools
import multiprocessing as mp
import time
from collections.abc import Callable
from typing import Any

from bench.common import (
    object_masks,
    photo_frame,
)
from bench.results import PartResults


def run(batch_limit: int = 32, n: int = 384) -> PartResults:
    """Saturation of a vLLM-like server (tests/adapters/loopback.py `ContinuousBatching`, in its own
    process): at most `batch_limit` sequences decode together, each engine step takes 15 ms + 0.5 ms per
    running sequence, an answer is 60 tokens. Its most requests per second, a full batch all the time, is
    the ideal. The requests are the describe stage's own: DAM requests for 1296x968 frames (downscaled to
    DAM's views, objects of 0.1-40% of the frame), sent by one worker's ChatClient at `max_concurrency` 1x
    and 2x the batch limit; the server's time-averaged batch says the same from its side."""
    results = PartResults("saturation")
    from oval.adapters.real.chat import ChatClient, user_message
    from oval.adapters.real.dam_view import request_image_url
    from oval.adapters.real.language import DamCaptioner
    from oval.config import CaptionerEndpointConfig, RetryConfig
    from oval.prompts import render
    from tests.adapters.loopback import batching_max_rate, serve_in_process

    model = {"batch_limit": batch_limit, "step_s": 0.015, "step_per_seq_s": 0.0005, "tokens": 60}
    ideal = batching_max_rate(**model)
    ctx = mp.get_context("spawn")
    commands, replies = ctx.Queue(), ctx.Queue()
    server = ctx.Process(target=serve_in_process, args=(commands, replies), kwargs=model, daemon=True)
    server.start()
    url = f"http://127.0.0.1:{replies.get(timeout=120)}"

    def busy() -> float:
        commands.put("busy")
        return replies.get(timeout=30)

    frame = photo_frame(1296, 968)
    masks = object_masks(1296, 968, 48)
    text = "\n" + render("describe")
    views = {k: CaptionerEndpointConfig.model_fields[k].default for k in ("view_size", "view_steps")}  # the adapter's
    bodies = [
        {
            "messages": user_message(text, request_image_url(frame, m, views["view_size"], views["view_steps"])),
            "max_tokens": 512,
        }
        for m in masks
    ]
    mib = sum(len(b["messages"][0]["content"][0]["image_url"]["url"]) for b in bodies) / len(bodies) / 2**20
    measured: dict[str, tuple[float, float]] = {}

    def measure(name: str, send: Callable[[], list[Any]]) -> None:
        b0, started = busy(), time.perf_counter()
        answers = send()
        wall = time.perf_counter() - started
        occupancy = (busy() - b0) / wall / batch_limit
        measured[name] = (sum(isinstance(a, str) for a in answers) / wall, occupancy)

    requests = [bodies[i % len(bodies)] for i in range(n)]
    for k in (1, 2):
        endpoint = CaptionerEndpointConfig(base_url=url, model="m", max_concurrency=k * batch_limit)
        client = ChatClient(endpoint, RetryConfig())
        client.run_all(bodies[:batch_limit])  # warm up: connections open
        measure(f"{k}x", functools.partial(client.run_all, requests))
        client.close()
    # The describe path itself: encoding on the worker's threads while earlier requests are in flight.
    dam = DamCaptioner(
        CaptionerEndpointConfig(base_url=url, model="m", max_concurrency=batch_limit, encode_threads=2), RetryConfig()
    )
    items = [(frame, masks[:48]) for _ in range(4)]
    cpu0 = time.process_time()
    measure("describe", lambda: [c for group in dam.describe_many(items) for c in group])
    encode_ms = (time.process_time() - cpu0) / (4 * 48) * 1000
    # Consecutive shards of 48 requests each, as a describe worker meets them: one at a time (each shard's
    # tail drains before the next starts), and two in flight (resources.describe.shards_in_flight: 2).
    shards = [[(frame, masks[24 * (i % 2) : 24 * (i % 2) + 24])] * 2 for i in range(8)]
    measure("one shard at a time", lambda: [c for shard in shards for g in dam.describe_many(shard) for c in g])
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        measure(
            "two in flight", lambda: [c for groups in pool.map(dam.describe_many, shards) for g in groups for c in g]
        )
    dam.client.close()
    commands.put("stop")
    server.join(timeout=10)
    for k in (1, 2):
        rate, occupancy = measured[f"{k}x"]
        results.record(
            f"server saturation at {k}x its batch limit (achieved / the vLLM-like server's maximum req/s)",
            rate / ideal,
            ">= 0.9" if k == 1 else "cost, no target",
            rate / ideal >= 0.9 if k == 1 else True,
            f"{rate:.1f} of {ideal:.1f} req/s; the server's mean batch {occupancy * batch_limit:.1f} of "
            f"{batch_limit} ({occupancy:.2f}); max_concurrency {k * batch_limit}, {n} DAM requests of "
            f"{mib:.2f} MiB on average (1296x968 frames at DAM's 384-px views), 60-token answers, engine step "
            "15 ms + 0.5 ms per sequence, the server in its own process",
        )
    rate, occupancy = measured["describe"]
    cores = ideal * encode_ms / 1000
    results.record(
        "describe's DAM requests, encoding included: achieved / the server's maximum req/s (2 cores)",
        rate / ideal,
        "cost, no target (bound by this machine's 2 cores)",
        True,
        f"{rate:.1f} of {ideal:.1f} req/s, the server's mean batch {occupancy * batch_limit:.1f} of {batch_limit}; "
        f"the worker spends {encode_ms:.0f} CPU-ms per request (view downscale, PNG, base64, JSON), so keeping "
        f"one such server full takes about {cores:.1f} cores of describe workers (encode_threads 2, "
        f"max_concurrency {batch_limit}, {4 * 48} requests)",
    )
    one, two = measured["one shard at a time"], measured["two in flight"]
    results.record(
        "describe over consecutive shards: two in flight / one at a time (achieved req/s)",
        two[0] / one[0],
        "cost, no target",
        True,
        f"8 shards of 48 DAM requests (1296x968): one at a time {one[0]:.1f} req/s (server's mean batch "
        f"{one[1] * batch_limit:.1f} of {batch_limit}), two in flight {two[0]:.1f} req/s "
        f"({two[1] * batch_limit:.1f}); "
        f"max_concurrency {batch_limit} caps both; the server's maximum {ideal:.1f}",
    )
    return results
