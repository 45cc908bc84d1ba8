"""moto's S3 protocol server on loopback, with a count of the requests it answered by kind.

The same server as `moto.server.ThreadedMotoServer` (moto's WSGI app under werkzeug), wrapped in a
middleware that tallies each request as LIST, GET, HEAD, PUT, POST or DELETE, so a test or the benchmark
can state what a command cost in S3 requests. Used by the test fixtures and by `make bench`.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
from collections.abc import Callable, Iterable
from typing import Any


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def request_kind(method: str, path: str, query: str) -> str:
    """LIST for a listing (a GET on a bucket, `list-type=2` or not), else the HTTP method."""
    bucket_only = path.strip("/").count("/") == 0
    if method == "GET" and (bucket_only or "list-type=" in query):
        return "LIST"
    return method


class S3Server:
    """`with S3Server() as server:` starts it; `server.url`, `server.counts`, `server.reset()`."""

    def __init__(self) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.counts: collections.Counter[str] = collections.Counter()
        self.log: list[tuple[str, str]] = []  # (kind, path?query) of every request since the last reset
        self._lock = threading.Lock()
        self._server: Any = None
        self._thread: threading.Thread | None = None

    def _count(self, app: Callable) -> Callable:
        def counted(environ: dict, start_response: Callable) -> Iterable[bytes]:
            path, query = environ.get("PATH_INFO", ""), environ.get("QUERY_STRING", "")
            kind = request_kind(environ["REQUEST_METHOD"], path, query)
            with self._lock:
                self.counts[kind] += 1
                self.log.append((kind, f"{path}?{query}" if query else path))
            return app(environ, start_response)

        return counted

    def reset(self) -> None:
        with self._lock:
            self.counts.clear()
            self.log.clear()

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def start(self) -> S3Server:
        from moto.server import DomainDispatcherApplication, create_backend_app
        from werkzeug.serving import make_server

        logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per request otherwise
        app = self._count(DomainDispatcherApplication(create_backend_app))
        self._server = make_server("127.0.0.1", self.port, app, threaded=True)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            assert self._thread is not None
            self._thread.join()

    def __enter__(self) -> S3Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def settings(self) -> dict[str, str]:
        """The standard AWS settings that point a client (OVAL, boto3, pyarrow through OVAL) at this server."""
        return {
            "AWS_ENDPOINT_URL": self.url,
            "AWS_ACCESS_KEY_ID": "test",
            "AWS_SECRET_ACCESS_KEY": "test",
            "AWS_REGION": "us-east-1",
        }


__all__ = ["S3Server", "free_port", "request_kind"]
