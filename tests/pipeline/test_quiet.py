"""Ray's output while it runs (`oval.pipeline.quiet.native_stderr_to`): in the run's log, never in the terminal
or in a command's output."""

from __future__ import annotations

import os
import sys
import threading

from oval.pipeline.quiet import native_stderr_to


def test_what_another_thread_prints_to_stdout_and_what_fd_2_gets_go_to_the_log(tmp_path, capfd):
    """As Ray's driver prints a raylet's message: `print` to `sys.stdout` from its own thread. Before, that
    line reached stdout, ahead of `oval label --json`'s JSON."""
    log = tmp_path / "logs" / "ray.log"

    def raylet_message() -> None:
        print("(raylet) WARNING: 12 PYTHON worker processes have been started on node: n1", file=sys.stdout)

    with native_stderr_to(str(log)) as terminal:
        thread = threading.Thread(target=raylet_message)
        thread.start()
        thread.join()
        os.write(2, b"[core_worker.cc:123] a native warning\n")
        terminal.write("progress\n")
    print('{"complete": true}')
    out, err = capfd.readouterr()
    assert out == '{"complete": true}\n'
    assert err == "progress\n"
    assert log.read_text().splitlines() == [
        "(raylet) WARNING: 12 PYTHON worker processes have been started on node: n1",
        "[core_worker.cc:123] a native warning",
    ]
