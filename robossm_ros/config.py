"""Configuration dataclasses: each field declares its default, its help and its valid values once.

A config is a dataclass whose fields are made with :func:`option`::

    @dataclass
    class RunConfig:
        epochs: int = option(20, help="passes over the training queries", range=(1, None))
        stage: str = option("policy", help="what is trained", choices=("policy", "encoder"))

        def __post_init__(self):
            check_fields(self)  # every field against its range / choices; then the checks across fields

The command line is derived from the same fields (:func:`add_options`, :func:`build`): one option per
field, named like it (``prompt_demos`` -> ``--prompt-demos``), parsed as the field's type, its help ending
in the field's default. A bool is a ``--x / --no-x`` pair; a list takes several values (``nargs="+"``),
one comma-separated value (``sep=","``: ``--prompt-demos 1,2,4``) or a repeated option (``repeat=True``).
An option the user does not give is absent from the parsed Namespace, so the dataclass default is the
only default. A value outside its field's range fails with one line naming the option (:func:`build`);
argparse refuses one outside its choices (usage and error, exit 2), and shows the choices in ``--help``.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import MISSING
from pathlib import Path
from typing import Any


@dataclasses.dataclass(frozen=True)
class Range:
    """The numbers a field takes: ``lo`` to ``hi`` inclusive (``lo_open``: above ``lo``); None = unbounded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def __contains__(self, value) -> bool:
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return self.hi is None or value <= self.hi

    def __str__(self) -> str:
        if self.lo is None:
            return f"a value <= {self.hi}"
        if self.hi is None:
            return f"a value {'>' if self.lo_open else '>='} {self.lo}"
        return f"a value in {'(' if self.lo_open else '['}{self.lo}, {self.hi}]"


class FieldError(ValueError):
    """A config field holds a value it does not take; the command line names its option instead."""

    def __init__(self, field: str, value: Any, expected: str):
        self.field, self.value, self.expected = field, value, expected
        super().__init__(f"{field}={value!r}: expected {expected}")


def option(default: Any = MISSING, *, help: str, range: tuple | Range | None = None,  # noqa: A002
           choices: Iterable | None = None, metavar: str | None = None, sep: str | None = None,
           repeat: bool = False) -> Any:
    """A dataclass field with its help and valid values (see the module docstring).

    Args:
        default: the default; a list is copied for each instance. Leave it out for a required field.
        help: what the field means (the option's help; the default is appended to it).
        range: ``(lo, hi)`` inclusive, None for an open end, or a :class:`Range`; a list's every element.
        choices: the values it takes (a list's every element).
        metavar: how the option's value is shown in ``--help``.
        sep: a list field's one command-line value split at ``sep`` (``1,2,4``).
        repeat: a list field's option is given once per element (``--checkpoint A --checkpoint B``).
    """
    meta: dict[str, Any] = {"help": help, "sep": sep, "repeat": repeat, "metavar": metavar,
                            "choices": tuple(choices) if choices is not None else None,
                            "range": range if range is None or isinstance(range, Range) else Range(*range)}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=functools.partial(type(default), default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def default_of(f: dataclasses.Field) -> Any:
    """The default of field ``f`` (MISSING for a required field)."""
    if f.default_factory is not MISSING:
        return f.default_factory()
    return f.default


def problem(f: dataclasses.Field, value: Any) -> str | None:
    """What field ``f`` expects, when ``value`` is outside its range or choices; None when it fits."""
    rng, choices = f.metadata.get("range"), f.metadata.get("choices")
    if value is None or (rng is None and choices is None):
        return None
    for v in value if isinstance(value, (list, tuple)) else (value,):
        if choices is not None and v not in choices:
            return f"one of {', '.join(map(str, choices))}"
        if rng is not None and not isinstance(v, bool) and v not in rng:
            return str(rng)
    return None


def check_fields(cfg) -> None:
    """Check every field of the dataclass instance ``cfg`` against its declared range and choices.

    Raises:
        FieldError: the first field outside them, naming it, its value and what it expects.
    """
    for f in dataclasses.fields(cfg):
        expected = problem(f, getattr(cfg, f.name))
        if expected:
            raise FieldError(f.name, getattr(cfg, f.name), expected)


# ------------------------------------------------------------------------------------ command line
@dataclasses.dataclass(frozen=True)
class Option:
    """One field of a config dataclass as a command-line option."""

    field: dataclasses.Field
    kind: type
    """The type of the value, of each element for a list field."""
    many: bool
    """A list (or tuple) field."""
    count: int | None = None
    """A fixed-length tuple field's length."""
    container: type = list
    """What a list field's values are collected in: list or tuple."""

    @property
    def name(self) -> str:
        return self.field.name

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def required(self) -> bool:
        return self.field.default is MISSING and self.field.default_factory is MISSING

    @property
    def default(self) -> Any:
        return default_of(self.field)

    def text(self, value: Any) -> str:
        """``value`` as it is written on the command line."""
        if self.many and isinstance(value, (list, tuple)):
            return (self.field.metadata["sep"] or " ").join(map(str, value))
        return str(value)

    def help(self) -> str:
        """The field's help, ending in its default (none shown for an empty or None default)."""
        default = self.default
        if default is MISSING or default is None or default in ("", [], ()):
            return self.field.metadata["help"]
        return f"{self.field.metadata['help']} (default: {self.text(default)})"

    def argparse_kwargs(self, required: bool = True) -> dict[str, Any]:
        """``add_argument`` keywords: no default (an option not given stays out of the Namespace)."""
        meta = self.field.metadata
        kw: dict[str, Any] = {"default": argparse.SUPPRESS, "help": self.help().replace("%", "%%")}
        if self.kind is bool and not self.many:
            return kw | {"action": argparse.BooleanOptionalAction}
        if meta["metavar"]:
            kw["metavar"] = meta["metavar"]
        if meta["choices"] is not None and not (self.many and meta["sep"]):  # a split list: check_fields checks
            kw["choices"] = meta["choices"]
        if self.many and meta["sep"]:
            kw["type"] = functools.partial(_split, self.kind, meta["sep"])
        elif self.many and meta["repeat"]:
            kw |= {"action": "append", "type": self.kind}
        elif self.many:
            kw |= {"nargs": self.count or "+", "type": self.kind}
        else:
            kw["type"] = self.kind
        if required and self.required:
            kw["required"] = True
        return kw


class HelpFormatter(argparse.HelpFormatter):
    """argparse's help layout, never breaking a line inside an option name (``--over-ros``)."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


def _split(kind: type, sep: str, text: str) -> list:
    try:
        return [kind(v) for v in text.split(sep) if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {kind.__name__} values separated by {sep!r}, "
                                         f"got {text!r}") from None


@functools.lru_cache(maxsize=None)
def options(cls: type) -> tuple[Option, ...]:
    """The options of config dataclass ``cls``, in field order."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        kind, many, count, container = hints[f.name], False, None, list
        if typing.get_origin(kind) in (typing.Union, types.UnionType):  # X | None
            kind = next(a for a in typing.get_args(kind) if a is not type(None))
        if typing.get_origin(kind) in (list, tuple):
            args = [a for a in typing.get_args(kind) if a is not Ellipsis]
            count = len(args) if typing.get_origin(kind) is tuple and Ellipsis not in typing.get_args(kind) else None
            kind, many, container = args[0], True, typing.get_origin(kind)
        if kind not in (bool, int, float, str, Path):
            raise TypeError(f"{cls.__name__}.{f.name}: no command-line form for type {hints[f.name]}")
        if "help" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: declare it with robossm_ros.config.option(help=...)")
        out.append(Option(f, kind, many, count, container))
    return tuple(out)


def add_options(parser, *classes: type, required: bool = True) -> list[argparse.Action]:
    """Add one option per field of each config dataclass in ``classes`` to ``parser`` (or a group).

    Args:
        required: a field without a default is a required option (else the caller checks it).
    """
    return [parser.add_argument(o.flag, **o.argparse_kwargs(required)) for cls in classes for o in options(cls)]


def given(args: argparse.Namespace | Mapping, cls: type) -> dict[str, Any]:
    """The values of ``cls``'s fields the user gave (those in ``args``)."""
    values = args if isinstance(args, Mapping) else vars(args)
    return {o.name: o.container(values[o.name]) if o.many and isinstance(values[o.name], list) else values[o.name]
            for o in options(cls) if o.name in values}


def build(cls: type, args: argparse.Namespace | Mapping):
    """``cls`` from the options given in ``args``, its defaults for the rest.

    Raises:
        ValueError: a value ``cls`` does not take, naming the option (``--keypoints 100: expected ...``).
    """
    try:
        return cls(**given(args, cls))
    except FieldError as exc:
        opt = next((o for o in options(cls) if o.name == exc.field), None)
        if opt is None:
            raise
        raise ValueError(f"{opt.flag} {opt.text(exc.value)}: expected {exc.expected}") from None
