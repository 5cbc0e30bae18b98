"""Parsing text from outside: YAML without anchors or aliases, YAML and JSON nested at most MAX_DEPTH levels."""
from __future__ import annotations

import json
import time

import pytest

from robossm_ros.data.parsing import MAX_DEPTH, check_depth, load_json, load_yaml
from tests.data.bomb_helpers import alias_bomb


def test_plain_yaml_loads_as_before():
    text = "a: [1, 2.5, 'x']\nb: {c: true, d: null}\ne: ''\n"
    assert load_yaml(text) == {"a": [1, 2.5, "x"], "b": {"c": True, "d": None}, "e": ""}


@pytest.mark.parametrize("levels", [7, 9])
def test_an_alias_bomb_is_refused_before_anything_is_built(levels):
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as exc:
        load_yaml("top:\n" + alias_bomb(levels, "  "))
    assert time.perf_counter() - t0 < 1.0
    msg = str(exc.value)
    assert msg.startswith("field 'top.lol0' (line 2): YAML anchor &a0: anchors and aliases are not accepted"), msg
    assert "\n" not in msg


@pytest.mark.parametrize("text,says", [
    ("a: [1, {b: &x 3}]", "field 'a[1].b' (line 1): YAML anchor &x"),
    ("a: 1\nb: [1, 2, *y]\n", "field 'b[2]' (line 2): YAML alias *y"),  # an alias alone (unknown anchor)
    ("&r [1]", "the document (line 1): YAML anchor &r"),
    ("base: &b {x: 1}\nother:\n  <<: *b\n", "field 'base' (line 1): YAML anchor &b"),  # merge keys need one
])
def test_each_anchor_or_alias_is_named_by_its_field(text, says):
    with pytest.raises(ValueError, match="anchors and aliases are not accepted") as exc:
        load_yaml(text)
    assert str(exc.value).startswith(says), exc.value


def test_yaml_depth_is_bounded_on_the_event_stream():
    assert load_yaml("x: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1)) is not None  # 32 levels with the top
    with pytest.raises(ValueError, match=f"nested deeper than {MAX_DEPTH} levels"):
        load_yaml("x: " + "[" * MAX_DEPTH + "]" * MAX_DEPTH)
    with pytest.raises(ValueError, match="nested deeper"):  # before the parser's own limit (1000 flow levels)
        load_yaml("[" * 900 + "]" * 900)


def test_json_depth_is_bounded_whatever_the_interpreter_stack():
    assert load_json('{"a": [1, {"b": null}]}') == {"a": [1, {"b": None}]}
    assert load_json("[" * MAX_DEPTH + "]" * MAX_DEPTH) is not None
    with pytest.raises(ValueError, match=f"nested deeper than {MAX_DEPTH} levels"):
        load_json("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1))
    # ~900 levels parse with json.loads and then break whatever walks them next (json.dumps in a deeper frame)
    deep = '{"x": ' + "[" * 900 + "]" * 900 + "}"
    assert json.loads(deep)
    with pytest.raises(ValueError, match="nested deeper"):
        load_json(deep)
    with pytest.raises(ValueError, match="nested deeper"):  # json.loads: RecursionError
        load_json("[" * 100_000 + "]" * 100_000)
    with pytest.raises(json.JSONDecodeError):
        load_json('{"a": ')


def test_check_depth_measures_without_recursing():
    value: list = []
    for _ in range(10_000):
        value = [value]
    with pytest.raises(ValueError, match="nested deeper"):
        check_depth(value)
    check_depth({"a": [{"b": (1, 2)}]}, max_depth=4)
    with pytest.raises(ValueError):
        check_depth({"a": [{"b": (1, 2)}]}, max_depth=3)
