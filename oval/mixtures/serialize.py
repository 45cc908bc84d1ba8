"""JSON text built column-wise in Arrow: string literals, and the conversation lines of a mixture shard.

A mixture writes one JSON map per example and one JSONL line per example; built one `json.dumps` at a time,
that was most of `oval mix`'s CPU. Here every string is escaped once per column and the pieces are joined by
Arrow kernels; the text is the same as `json.dumps(..., ensure_ascii=False)` gives (a test compares them).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

# Control characters other than the newline, which json.dumps writes as a \u escape or a short one: rare in
# labels and descriptions, so an array holding one is escaped in Python instead of by the kernels below.
_RARE = "[\\x00-\\x09\\x0b-\\x1f]"


def json_strings(values: pa.Array | pa.ChunkedArray) -> pa.Array:
    """Each string as the JSON literal `json.dumps(s, ensure_ascii=False)` writes (quotes included)."""
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if len(values) and pc.any(pc.match_substring_regex(values, _RARE)).as_py():
        return pa.array([json.dumps(v, ensure_ascii=False) for v in values.to_pylist()], pa.string())
    escaped = pc.replace_substring(values, "\\", "\\\\")
    escaped = pc.replace_substring(escaped, '"', '\\"')
    escaped = pc.replace_substring(escaped, "\n", "\\n")
    return pc.binary_join_element_wise('"', escaped, '"', "")


def concat(*pieces: Any) -> pa.Array:
    """Elementwise concatenation of string arrays and str constants."""
    return pc.binary_join_element_wise(*pieces, "")


def join_lists(offsets: Any, items: pa.Array, separator: str = ",") -> pa.Array:
    """Per row, the items between consecutive offsets joined by `separator`."""
    return pc.binary_join(pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), items), separator)


def conversation(example: dict[str, Any]) -> dict[str, Any]:
    """One example in the conversation format Qwen-VL fine-tuning code reads."""
    return {
        "id": example["example_id"],
        "image": example["image_path"],
        "conversations": [
            {"from": "human", "value": example["prompt"]},
            {"from": "gpt", "value": example["answer"]},
        ],
    }


def conversation_lines(examples: pa.Table) -> bytes:
    """The JSONL of a table of examples: `json.dumps(conversation(e), ensure_ascii=False)` per line."""
    if not examples.num_rows:
        return b""
    lines = concat(
        '{"id": ',
        json_strings(examples.column("example_id")),
        ', "image": ',
        json_strings(examples.column("image_path")),
        ', "conversations": [{"from": "human", "value": ',
        json_strings(examples.column("prompt")),
        '}, {"from": "gpt", "value": ',
        json_strings(examples.column("answer")),
        "}]}\n",
    )
    return string_bytes(lines)


def string_bytes(strings: pa.Array) -> bytes:
    """A string array's values back to back, as UTF-8: its data buffer between the first and last offsets,
    with no Python string made per row."""
    if strings.null_count:
        raise ValueError("string_bytes: the array has nulls")
    width = np.int64 if pa.types.is_large_string(strings.type) else np.int32
    size = np.dtype(width).itemsize
    offsets = np.frombuffer(strings.buffers()[1], dtype=width, count=len(strings) + 1, offset=strings.offset * size)
    begin, end = (int(offsets[0]), int(offsets[-1])) if len(strings) else (0, 0)
    return strings.buffers()[2][begin:end].to_pybytes() if end > begin else b""


__all__ = ["concat", "conversation", "conversation_lines", "join_lists", "json_strings", "string_bytes"]
