"""Ray lives in one room: `oval/pipeline/execute.py` is the only module that imports it."""

import ast
from pathlib import Path

import oval


def test_only_the_execute_module_imports_ray():
    root = Path(oval.__file__).parent
    importers = set()
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            if any(n == "ray" or n.startswith("ray.") for n in names):
                importers.add(path.relative_to(root).as_posix())
    assert importers == {"pipeline/execute.py"}
