"""The one line a command ends with on an error a user can fix."""

from __future__ import annotations

import errno
import os

from oval.cli.errors import describe


def test_an_os_error_names_its_file_first_as_the_user_typed_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    missing = FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), "answers.jsonl")
    assert describe(missing) == "answers.jsonl: no such file or directory"
    denied = PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(tmp_path / "runs" / "x"))
    assert describe(denied) == "runs/x: permission denied"  # relative under the working directory
    elsewhere = FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), "/nonexistent/a.jsonl")
    assert describe(elsewhere) == "/nonexistent/a.jsonl: no such file or directory"


def test_other_errors_are_their_own_message():
    assert describe(OSError("the bucket is unreachable")) == "the bucket is unreachable"  # no file, no errno
    assert describe(ValueError("--images must be at least 1")) == "--images must be at least 1"
    assert describe("no such run directory") == "no such run directory"
