"""Parsing text that comes from outside the package (bags' metadata.yaml and the JSON records in it,
checkpoints' config.json, results files): YAML and JSON whose parsed value is never larger than its text.

A size limit on the text bounds what is built only if nothing in the text stands for more than itself.
In YAML an alias (``*a``) repeats the whole value its anchor (``&a``) names, so nine levels of nine aliases
in a few hundred bytes stand for 9**9 strings ("billion laughs"): built as shared references they cost
nothing, but printing, copying or comparing them walks every one. :func:`load_yaml` refuses anchors and
aliases (and with them merge keys, which need an alias), so every value it returns is written out in the
text. Both loaders also bound the nesting depth: a deep value parses (or not: ``RecursionError``) and then
fails in whatever walks it next.
"""
from __future__ import annotations

import json
from typing import Any

import yaml

MAX_DEPTH = 32
"""Deepest nesting of mappings and lists accepted (rosbag2's metadata.yaml is 8 levels deep, the deepest
config.json or results line this package writes 5)."""

_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present: ~10x the pure-Python parse
_NODE_EVENTS = (yaml.ScalarEvent, yaml.AliasEvent, yaml.MappingStartEvent, yaml.SequenceStartEvent)
_OPEN_EVENTS = (yaml.MappingStartEvent, yaml.SequenceStartEvent)
_CLOSE_EVENTS = (yaml.MappingEndEvent, yaml.SequenceEndEvent)


class _Level:
    """Where the event stream is inside one open mapping or list (for naming the field of an error)."""

    def __init__(self, is_map: bool) -> None:
        self.is_map, self.key, self.index, self.expect_key = is_map, "?", -1, True

    def enter(self, event) -> None:
        """Account for the next node of this level: a key or a value of a mapping, an item of a list."""
        if not self.is_map:
            self.index += 1
        elif self.expect_key:
            self.key = event.value if isinstance(event, yaml.ScalarEvent) else "?"
        self.expect_key = not self.expect_key

    def name(self) -> str:
        return f"[{self.index}]" if not self.is_map else f".{self.key}"


def _field(levels: list[_Level]) -> str:
    where = "".join(lv.name() for lv in levels).lstrip(".")
    return f"field {where!r}" if where else "the document"


def load_yaml(text: str, max_depth: int = MAX_DEPTH) -> Any:
    """The value of the YAML document ``text``, safe types only, after its event stream was checked: no
    anchor or alias, nesting at most ``max_depth`` levels. The check runs on the parser's flat event stream,
    before any object is built, so neither an expansion nor a nesting can cost more than the text.

    Raises:
        ValueError: one line naming the field (its keys and list indices from the top, e.g.
            ``a.b[2].c``) and its line (from 1); ``yaml.YAMLError`` for text that is not YAML (its message
            spans several lines: the caller joins them).
    """
    levels: list[_Level] = []
    for event in yaml.parse(text, Loader=_LOADER):
        if isinstance(event, _NODE_EVENTS):
            if levels:
                levels[-1].enter(event)
            if event.anchor:  # an AliasEvent's anchor is the one it repeats
                what = f"alias *{event.anchor}" if isinstance(event, yaml.AliasEvent) else f"anchor &{event.anchor}"
                raise ValueError(f"{_field(levels)} (line {event.start_mark.line + 1}): YAML {what}: anchors and "
                                 f"aliases are not accepted (each alias repeats its anchor's whole value, so a "
                                 f"few kB can stand for gigabytes)")
            if isinstance(event, _OPEN_EVENTS):
                if len(levels) == max_depth:
                    raise ValueError(f"{_field(levels)} (line {event.start_mark.line + 1}): nested deeper than "
                                     f"{max_depth} levels")
                levels.append(_Level(isinstance(event, yaml.MappingStartEvent)))
        elif isinstance(event, _CLOSE_EVENTS):
            levels.pop()
    return yaml.load(text, Loader=_LOADER)


def check_depth(value: Any, max_depth: int = MAX_DEPTH) -> None:
    """Raise ValueError if ``value`` (dicts and lists of JSON-like data) nests deeper than ``max_depth``.
    Iterative, so a value of any depth is measured without exhausting the stack."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list, tuple)):
            if depth > max_depth:
                raise ValueError(f"nested deeper than {max_depth} levels")
            stack.extend((v, depth + 1) for v in (item.values() if isinstance(item, dict) else item))


def load_json(text: str | bytes, max_depth: int = MAX_DEPTH) -> Any:
    """The value of the JSON text ``text``, nested at most ``max_depth`` levels (JSON has no references, so
    its value is never larger than its text).

    Raises:
        ValueError: not JSON (``json.JSONDecodeError``, a ValueError) or nested too deep; one line.
    """
    try:
        value = json.loads(text)
    except RecursionError:  # deeper than the interpreter's stack: certainly deeper than max_depth
        raise ValueError(f"nested deeper than {max_depth} levels") from None
    check_depth(value, max_depth)
    return value
