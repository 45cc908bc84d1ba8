"""A loopback OpenAI-compatible server (real HTTP on 127.0.0.1) that checks requests and answers by script."""

from __future__ import annotations

import base64
import io
import json
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np
from PIL import Image

Answer = tuple[int, dict[str, Any]]


class _Server(ThreadingHTTPServer):
    # A backlog like uvicorn's: with socketserver's default of 5, a client opening 32 connections at once
    # has SYNs dropped, and each waits a second before it tries again.
    request_queue_size = 2048
    daemon_threads = True


def chat_answer(content: str, finish_reason: str = "stop") -> Answer:
    return 200, {
        "id": "x",
        "object": "chat.completion",
        "created": 0,
        "model": "m",
        "choices": [
            {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": finish_reason}
        ],
    }


def image_of(request: dict[str, Any]) -> tuple[str, np.ndarray] | None:
    """(format, pixels) of the data-URL image in a request's last user message, if any."""
    for part in request["messages"][-1]["content"]:
        if isinstance(part, dict) and part.get("type") == "image_url":
            url = part["image_url"]["url"]
            head, data = url.split(",", 1)
            img = Image.open(io.BytesIO(base64.b64decode(data)))
            return head, np.asarray(img)
    return None


def text_of(request: dict[str, Any]) -> str:
    return "".join(
        p["text"] for p in request["messages"][-1]["content"] if isinstance(p, dict) and p.get("type") == "text"
    )


class Loopback:
    """`answer(path, request, headers) -> (status, body)`; every request is recorded in `requests`."""

    def __init__(self, answer: Callable[[str, dict[str, Any], dict[str, str]], Answer], port: int = 0) -> None:
        self.answer = answer
        self.requests: list[tuple[str, dict[str, Any], dict[str, str]]] = []
        self.arrived: list[float] = []  # time.monotonic() of each request's arrival
        self.connections: set[tuple[str, int]] = set()  # client (host, port) pairs: one per TCP connection
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"  # keep-alive, as uvicorn and vLLM's server: clients reuse connections

            def do_POST(self) -> None:  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                headers = {k.lower(): v for k, v in self.headers.items()}
                with outer.lock:
                    outer.requests.append((self.path, body, headers))
                    outer.arrived.append(time.monotonic())
                    outer.connections.add(self.client_address)
                status, payload = outer.answer(self.path, body, headers)
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args: Any) -> None:
                pass

        self.server = _Server(("127.0.0.1", port), Handler)  # port 0: any free one
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}"

    def __enter__(self) -> Loopback:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


def batching_max_rate(batch_limit: int, step_s: float, step_per_seq_s: float, tokens: int) -> float:
    """Requests per second of `ContinuousBatching` with its batch always full: the most it can serve."""
    return batch_limit / (tokens * (step_s + step_per_seq_s * batch_limit))


class ContinuousBatching:
    """An `answer` for `Loopback` that serves like vLLM's scheduler: at most `batch_limit` sequences decode
    together, each engine step takes `step_s + step_per_seq_s * running` seconds, a request needs `tokens`
    steps (its answer length), and the rest wait in the queue. So throughput rises with concurrency up to
    the batch limit and latency grows with the batch, unlike a fixed-latency server.

    `max_rate` is the most requests per second it can answer (a full batch all the time); `occupancy()`
    is the time-averaged running batch over a window, divided by the limit."""

    def __init__(
        self,
        batch_limit: int = 32,
        step_s: float = 0.015,
        step_per_seq_s: float = 0.0005,
        tokens: int = 60,
        text: str = "A medium-sized gray box with a lid on the wooden shelf, in front of the white wall.",
    ) -> None:
        self.batch_limit, self.step_s, self.step_per_seq_s, self.tokens, self.text = (
            batch_limit,
            step_s,
            step_per_seq_s,
            tokens,
            text,
        )
        self._cv = threading.Condition()
        self._waiting: list[list[Any]] = []
        self._running: list[list[Any]] = []
        self._busy = 0.0  # integral of the running batch size over time
        self.peak = 0  # the largest batch decoded together
        self._thread = threading.Thread(target=self._engine, daemon=True)
        self._thread.start()

    @property
    def max_rate(self) -> float:
        return batching_max_rate(self.batch_limit, self.step_s, self.step_per_seq_s, self.tokens)

    def busy(self) -> float:
        """Sequence-seconds decoded so far (divide a window's difference by its length and the limit)."""
        with self._cv:
            return self._busy

    def _engine(self) -> None:
        while True:
            with self._cv:
                while not self._waiting and not self._running:
                    self._cv.wait()
                while self._waiting and len(self._running) < self.batch_limit:
                    self._running.append(self._waiting.pop(0))
                running = list(self._running)
                self.peak = max(self.peak, len(running))
            step = self.step_s + self.step_per_seq_s * len(running)
            time.sleep(step)
            with self._cv:
                self._busy += step * len(running)
                for item in running:
                    item[0] -= 1
                    if item[0] == 0:
                        self._running.remove(item)
                        item[1].set()

    def __call__(self, path: str, request: dict[str, Any], headers: dict[str, str]) -> Answer:
        item = [self.tokens, threading.Event()]
        with self._cv:
            self._waiting.append(item)
            self._cv.notify()
        item[1].wait()
        return chat_answer(self.text)


def serve_in_process(commands: Any, replies: Any, **batching: Any) -> None:
    """A `Loopback` with `ContinuousBatching(**batching)` in a process of its own (its parsing of multi-MB
    bodies is then not charged to the client). Replies with its port, then with the model's sequence-seconds
    so far for each "busy" command, until "stop"."""
    model = ContinuousBatching(**batching)
    with Loopback(model) as server:
        replies.put(server.server.server_address[1])
        for command in iter(commands.get, "stop"):
            replies.put(model.busy() if command == "busy" else None)
