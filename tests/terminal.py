"""A command under a pseudo-terminal, read as the person at that terminal would see it."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import signal
import subprocess
import termios
import time
from collections.abc import Iterator
from pathlib import Path

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def _as_a_shell_starts_it() -> None:
    """In the child: a session of its own whose controlling terminal is its stdin, so ^C typed there is a
    SIGINT, and SIGINT handled by default, as an interactive shell starts a command. A test run started in the
    background of a script (as CI may be) ignores SIGINT, and every process it starts inherits that."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


class Terminal:
    """`cmd` running with a pseudo-terminal `columns` wide as its stdin, stdout and stderr."""

    def __init__(self, cmd: list[str], columns: int = 80, cwd: Path | str | None = None) -> None:
        self.controller, terminal = pty.openpty()
        env = {**os.environ, "COLUMNS": str(columns), "LINES": "50", "TERM": "xterm-256color"}
        self.proc = subprocess.Popen(cmd, cwd=cwd, stdin=terminal, stdout=terminal, stderr=terminal, env=env,
                                     preexec_fn=_as_a_shell_starts_it)  # fmt: skip
        os.close(terminal)
        self.output = b""

    def chunks(self, poll_s: float = 0.05, timeout_s: float = 300) -> Iterator[bytes | None]:
        """What the command writes, as it comes (None after each `poll_s` with nothing new), until it closes
        the terminal or exits; then its exit status is in `returncode`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.controller], [], [], poll_s)
            if ready:
                try:
                    data = os.read(self.controller, 65536)
                except OSError:  # the child closed the terminal
                    break
                if not data:
                    break
                self.output += data
                yield data
            elif self.proc.poll() is not None:
                break
            else:
                yield None
        self.proc.wait(timeout=60)
        os.close(self.controller)

    def type(self, keys: bytes) -> None:
        os.write(self.controller, keys)

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def text(self) -> str:
        """Everything written so far, without escape codes and carriage returns."""
        return ANSI.sub("", self.output.decode("utf-8", "replace")).replace("\r", "")


def run_in_terminal(cmd: list[str], columns: int = 80, cwd: Path | str | None = None) -> Terminal:
    """`cmd` run to its end under a terminal `columns` wide."""
    terminal = Terminal(cmd, columns, cwd)
    for _ in terminal.chunks():
        pass
    return terminal
