"""A real Label Studio server on loopback for the review round-trip tests (its own venv, see the Makefile)."""

from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "0ba1d5e0c7f9a8b6d4e2f0a1b3c5d7e9f1a3b5c7"


def binary() -> str:
    found = os.environ.get("OVAL_LABEL_STUDIO") or str(ROOT / ".venv-labelstudio" / "bin" / "label-studio")
    if not os.path.exists(found):
        raise RuntimeError(f"{found}: Label Studio is not installed; `make install` makes .venv-labelstudio")
    return found


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LabelStudio:
    """`label-studio start` with a user and a legacy API token, local files served from `document_root`."""

    def __init__(self, data_dir: Path, document_root: Path) -> None:
        self.port, self.data_dir, self.document_root = _free_port(), data_dir, document_root
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = data_dir / "server.log"
        self.process: subprocess.Popen | None = None

    def __enter__(self) -> LabelStudio:
        env = {
            **os.environ,
            "LABEL_STUDIO_LOCAL_FILES_SERVING_ENABLED": "true",
            "LABEL_STUDIO_LOCAL_FILES_DOCUMENT_ROOT": str(self.document_root),
            "LABEL_STUDIO_DISABLE_SIGNUP_WITHOUT_LINK": "true",
        }
        env.pop("PYTHONPATH", None)
        args = [binary(), "start", "--no-browser", "--port", str(self.port), "--internal-host", "127.0.0.1"]
        args += ["--data-dir", str(self.data_dir), "--username", "reviewer@example.com", "--password", "review-1234"]
        args += ["--user-token", TOKEN, "--enable-legacy-api-token"]
        with open(self.log, "w") as log:
            self.process = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=self.data_dir)
        deadline = time.monotonic() + 300  # migrations on first start take 30-90 s on 2 cores
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"label-studio exited with {self.process.returncode}:\n{self.log.read_text()[-3000:]}"
                )
            try:
                if httpx.get(f"{self.url}/health", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(1)
        self.__exit__()
        raise RuntimeError(f"label-studio did not come up in 300 s:\n{self.log.read_text()[-3000:]}")

    def __exit__(self, *exc: object) -> None:
        if self.process and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Token {TOKEN}"}, timeout=60)
