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
import os
import sys
from collections.abc import Iterator
from typing import TextIO


@contextlib.contextmanager
def native_stderr_to(path: str) -> Iterator[TextIO]:
    """Redirect fd 2 and `sys.stdout` to `path`; yields a stream that still reaches the original stderr."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    sys.stderr.flush()
    sys.stdout.flush()
    saved = os.dup(2)
    log_fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    terminal = os.fdopen(os.dup(saved), "w", buffering=1)
    log = os.fdopen(os.dup(log_fd), "w", buffering=1)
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
