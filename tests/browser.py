"""OVAL's HTML pages opened in headless Chromium (Debian's), driven by Playwright, as a reviewer would open them.

A page is watched for what a person would notice or a browser would refuse: a script error, a Content-Security-
Policy refusal (Chromium logs it as a console error), a dialog (a model's text run as script), and any request
besides the page itself (the pages promise to fetch nothing).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = os.environ.get("OVAL_TEST_CHROMIUM", "/usr/bin/chromium")
# As a sandboxed machine with no network needs it: without the background-networking flags Chromium keeps
# trying Google's hosts; as root it cannot use its sandbox.
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@dataclass
class Watched:
    """A page and what it did besides rendering."""

    page: Any
    errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    dialogs: list[str] = field(default_factory=list)


@contextmanager
def chromium() -> Iterator[Any]:
    """A Playwright browser on Debian's Chromium (`make install` installs it)."""
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"{CHROMIUM} not found: the browser tests need Debian's chromium (`make install` installs it)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            yield browser
        finally:
            browser.close()


def open_page(browser: Any, path: Path | str, width: int = 1280, height: int = 900, fragment: str = "") -> Watched:
    """`path` opened from disk in a new page `width` x `height` CSS pixels, watched from before it loads."""
    page = browser.new_page(viewport={"width": width, "height": height})
    watched = Watched(page)
    page.on("console", lambda m: watched.errors.append(m.text) if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: watched.errors.append(str(e)))
    page.on("request", lambda r: watched.requests.append(r.url))

    def dialog(d: Any) -> None:
        watched.dialogs.append(d.message)
        d.dismiss()

    page.on("dialog", dialog)
    url = Path(path).resolve().as_uri()
    page.goto(url + fragment)
    watched.requests = [r for r in watched.requests if r != url + fragment]
    return watched
