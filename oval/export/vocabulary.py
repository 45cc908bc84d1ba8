"""The class list baked into a YOLOE export: a user's file, or LVIS's 1,203 categories by default."""

from __future__ import annotations

import hashlib
from pathlib import Path

DEFAULT_VOCABULARY = "lvis"


class VocabularyError(ValueError):
    """A vocabulary file that cannot be used, named with the line at fault."""


def read_vocabulary(path: str | Path) -> list[str]:
    """One class per line; blank lines and lines starting with '#' are skipped; no duplicates."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise VocabularyError(f"{path}: cannot read the vocabulary ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise VocabularyError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    names: list[str] = []
    seen: dict[str, int] = {}
    for number, line in enumerate(text.splitlines(), 1):
        name = " ".join(line.split())
        if not name or name.startswith("#"):
            continue
        if name in seen:
            raise VocabularyError(f"{path}:{number}: {name!r} repeats line {seen[name]}")
        seen[name] = number
        names.append(name)
    if not names:
        raise VocabularyError(f"{path}: no class names (one per line)")
    return names


def lvis_vocabulary() -> list[str]:
    """LVIS v1's 1,203 category names as ultralytics ships them (`cfg/datasets/lvis.yaml`), the open-vocabulary
    benchmark YOLOE is trained and evaluated for. Each is its first spelling ('aerosol can' of 'aerosol can/spray
    can'), or its second where two categories share the first ('bow weapon', 'bow decorative ribbons')."""
    from collections import Counter

    from oval.export._ultralytics import ultralytics

    utils = ultralytics().utils
    ROOT, YAML = utils.ROOT, utils.YAML  # noqa: N806

    spellings = [
        [s.strip() for s in n.split("/")]
        for _, n in sorted(YAML.load(ROOT / "cfg/datasets/lvis.yaml")["names"].items())
    ]
    shared = Counter(s[0] for s in spellings)
    return [s[1] if shared[s[0]] > 1 and len(s) > 1 else s[0] for s in spellings]


def vocabulary(source: str | Path | None) -> list[str]:
    """The names of `source`: a file, or the default (LVIS) when None or 'lvis'."""
    if source is None or str(source) == DEFAULT_VOCABULARY:
        return lvis_vocabulary()
    return read_vocabulary(source)


def vocabulary_sha256(names: list[str]) -> str:
    return hashlib.sha256("\n".join(names).encode()).hexdigest()[:16]


__all__ = ["DEFAULT_VOCABULARY", "VocabularyError", "read_vocabulary", "vocabulary", "vocabulary_sha256"]
