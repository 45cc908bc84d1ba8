"""What every `oval` command pays before it runs: the imports of the command line itself."""

from __future__ import annotations

import json
import subprocess
import sys

# Libraries no command needs to parse its arguments: pandas (pulled in by `pyarrow.dataset`, a third of the
# start), Ray (only `label`, `resume` and `mix` start it), torch and the export's model code.
HEAVY = ("pandas", "ray", "torch", "onnxruntime", "ultralytics", "segment_anything", "sklearn", "scipy")


def test_the_command_line_imports_none_of_the_heavy_libraries():
    code = f"import json, sys, oval.cli.main; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert json.loads(out) == []
