"""Evaluation scenes that must never enter the labels: lists shipped per dataset, lists in the data, user lists.

A list has one scene id or fnmatch pattern per line ('#' comments). Shipped (`exclusions/*.txt`):
ScanNet's official val (312) and test (100) scans, which include the retrieval benchmark's 30 largest
ReferIt3D scenes (ReferIt3D tests on ScanNet val); HM3D's val and test scenes (00800-00999); and
Matterport3D's 11 val and 18 test houses. Read from the dataset root when present: ScanNet's
`scannetv2_val.txt` / `scannetv2_test.txt` (also under Tasks/Benchmark/). Users add their own lists with
`exclude: [FILE, ...]` in the config or `--exclude FILE`."""

from __future__ import annotations

import fnmatch
import os
from importlib import resources

from oval.datasets.base import DatasetError
from oval.datasets.storage import DataRoot

IN_ROOT = {
    "scannet": (
        "scannetv2_val.txt",
        "scannetv2_test.txt",
        "Tasks/Benchmark/scannetv2_val.txt",
        "Tasks/Benchmark/scannetv2_test.txt",
    )
}


def parse_list(text: str) -> list[str]:
    return [line.split("#", 1)[0].strip() for line in text.splitlines() if line.split("#", 1)[0].strip()]


def shipped(dataset: str) -> list[str]:
    path = resources.files("oval.datasets").joinpath("exclusions", f"{dataset}.txt")
    return parse_list(path.read_text()) if path.is_file() else []


def exclusion_patterns(dataset: str, root: str, files: list[str], defaults: bool = True) -> dict[str, list[str]]:
    """Patterns by source (shipped list, file in the root, user file)."""
    out: dict[str, list[str]] = {}
    if defaults:
        if shipped(dataset):
            out[f"oval:{dataset}.txt"] = shipped(dataset)
        if "://" in root or os.path.isdir(root):
            data = DataRoot.open(root)
            for rel in IN_ROOT.get(dataset, ()):
                if data.is_file(rel):
                    out[f"{root}/{rel}"] = parse_list(data.read_bytes(rel).decode("utf-8", "replace"))
    for path in files:
        try:
            with open(path, encoding="utf-8") as f:
                out[path] = parse_list(f.read())
        except OSError as exc:
            raise DatasetError(f"{path}: cannot read exclusion list ({exc.strerror or exc})") from exc
    return out


def is_excluded(scene: str | None, patterns: list[str]) -> bool:
    return scene is not None and any(fnmatch.fnmatchcase(scene, p) for p in patterns)


__all__ = ["exclusion_patterns", "is_excluded", "parse_list", "shipped"]
