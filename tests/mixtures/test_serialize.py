"""JSON built by Arrow kernels is the text json.dumps writes, for the strings real labels and captions hold."""

import json

import pyarrow as pa
import pytest

from oval.mixtures.serialize import conversation, conversation_lines, join_lists, json_strings, string_bytes

TRICKY = [
    "",
    "a wooden chair",
    'the "good" chair',
    "a path C:\\rooms\\kitchen",
    "two lines\nof caption",
    "tab\tand carriage\rreturn",
    "a bell \x07 and a null \x00",
    "ein Stuhl \u00fc\u00df, \u6905\u5b50, \U0001f4ba",
    '\\"\n',
]


def test_json_strings_match_json_dumps_for_every_kind_of_string():
    assert json_strings(pa.array(TRICKY)).to_pylist() == [json.dumps(s, ensure_ascii=False) for s in TRICKY]
    # An array without control characters takes the kernel path; it must agree too.
    plain = [s for s in TRICKY if not any(ord(c) < 32 and c != "\n" for c in s)]
    assert len(plain) < len(TRICKY)
    assert json_strings(pa.chunked_array([plain[:3], plain[3:]])).to_pylist() == [
        json.dumps(s, ensure_ascii=False) for s in plain
    ]


def test_join_lists_splits_rows_at_the_offsets():
    assert join_lists([0, 2, 2, 3], pa.array(["a", "b", "c"])).to_pylist() == ["a,b", "", "c"]


def test_conversation_lines_are_the_conversation_format_one_json_per_line():
    examples = [
        {
            "example_id": f"e{i}",
            "image_path": f"scans/{s[:3]}.jpg",
            "prompt": f"<image>\n{s}",
            "answer": json.dumps([s]),
        }
        for i, s in enumerate(TRICKY)
    ]
    text = conversation_lines(pa.Table.from_pylist(examples)).decode()
    assert text == "".join(json.dumps(conversation(e), ensure_ascii=False) + "\n" for e in examples)
    assert [json.loads(line)["conversations"][0]["value"] for line in text.splitlines()] == [
        e["prompt"] for e in examples
    ]
    assert conversation_lines(pa.Table.from_pylist(examples).slice(0, 0)) == b""


def test_string_bytes_are_the_values_back_to_back_also_of_a_slice():

    values = pa.array(["ab", "", "cé\n", "😀"])
    assert string_bytes(values) == "abcé\n😀".encode()
    assert string_bytes(values.slice(1, 2)) == "cé\n".encode()
    assert string_bytes(values.slice(1, 1)) == string_bytes(pa.array([], pa.string())) == b""
    assert string_bytes(values.cast(pa.large_string()).slice(2)) == "cé\n😀".encode()
    with pytest.raises(ValueError, match="nulls"):
        string_bytes(pa.array(["a", None]))
