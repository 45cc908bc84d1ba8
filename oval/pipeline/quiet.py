"""Keep Ray's log lines out of the user's terminal and out of a command's output, in a log file of the run
instead.

Ray's core worker writes warnings straight to file descriptor 2, below Python's logging, so the only way to
route them is to point fd 2 at a file while Ray runs and draw progress on a duplicate of the real terminal.
Ray's driver also prints the messages the raylet sends it ("12 PYTHON worker processes have been started on
node ...", a task killed for memory) to `sys.stdout`, from a thread of its own and whatever `log_to_driver`
says: in `oval label --json` that line came before the JSON, so the output was no longer JSON. While Ray runs,
`sys.stdout` is the log file too.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from collections.abc import Iterator
from typing import TextIO


class _LogStream(io.TextIOWrapper):
    """The log file as `sys.stdout` while Ray runs. Whatever captures `sys.stdout` meanwhile keeps it after it is
    closed: `ray.init` runs colorama's `init`, whose exit hook asks the stream it found (rich's live-display
    proxy of this one) whether it is a terminal, and a closed file's `isatty` raises. In a terminal that printed
    a traceback after every run's summary. A closed log is no terminal."""

    def isatty(self) -> bool:
        return False if self.closed else super().isatty()


@contextlib.contextmanager
def native_stderr_to(path: str) -> Iterator[TextIO]:
    """Redirect fd 2 and `sys.stdout` to `path`; yields a stream that still reaches the original stderr."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    sys.stderr.flush()
    sys.stdout.flush()
    saved = os.dup(2)
    log_fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    terminal = os.fdopen(os.dup(saved), "w", buffering=1)
    log = _LogStream(open(os.dup(log_fd), "wb"), encoding="utf-8", errors="backslashreplace", line_buffering=True)
    os.dup2(log_fd, 2)
    try:
        with contextlib.redirect_stdout(log):
            yield terminal
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        os.close(log_fd)
        log.close()
        terminal.close()
