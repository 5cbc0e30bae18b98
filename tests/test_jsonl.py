"""JSON-lines files: a line nested too deep is skipped like a half-written one, and never written."""
from __future__ import annotations

import json

import pytest

from robossm_ros.data.parsing import MAX_DEPTH
from robossm_ros.jsonl import append_jsonl, read_jsonl


@pytest.mark.parametrize("levels", [900, 100_000])  # 900: json.loads parses it; 100000: RecursionError
def test_a_line_nested_too_deep_is_skipped_and_the_others_kept(tmp_path, capsys, levels):
    path = tmp_path / "rows.jsonl"
    append_jsonl(path, {"a": 1})
    with open(path, "a") as f:
        f.write('{"x": ' + "[" * levels + "]" * levels + "}\n")
    append_jsonl(path, {"b": 2})
    assert read_jsonl(path) == [{"a": 1}, {"b": 2}]
    assert f"{path}:2: ignoring" in capsys.readouterr().err


def test_a_row_that_reading_would_skip_is_never_written(tmp_path):
    path = tmp_path / "rows.jsonl"
    deep: dict = {"leaf": 1}
    for _ in range(MAX_DEPTH):
        deep = {"d": deep}
    with pytest.raises(ValueError, match=f"nested deeper than {MAX_DEPTH} levels"):
        append_jsonl(path, deep)
    assert not path.exists()
    ok = {"point": {"model": "m", "n": [1, 2]}, "outcome": {"success": True}}
    append_jsonl(path, ok)
    assert read_jsonl(path) == [ok] and json.loads(path.read_text()) == ok
