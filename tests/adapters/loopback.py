"""A loopback OpenAI-compatible server (real HTTP on 127.0.0.1) that checks requests and answers by script."""

from __future__ import annotations

import base64
import io
import json
import threading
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

    def __init__(self, answer: Callable[[str, dict[str, Any], dict[str, str]], Answer]) -> None:
        self.answer = answer
        self.requests: list[tuple[str, dict[str, Any], dict[str, str]]] = []
        self.lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                headers = {k.lower(): v for k, v in self.headers.items()}
                with outer.lock:
                    outer.requests.append((self.path, body, headers))
                status, payload = outer.answer(self.path, body, headers)
                data = json.dumps(payload).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args: Any) -> None:
                pass

        self.server = _Server(("127.0.0.1", 0), Handler)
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
