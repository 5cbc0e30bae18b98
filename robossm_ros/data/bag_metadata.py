"""metadata.yaml: the one loader of a bag's rosbag2_bagfile_information, and what each of its fields may be.

Every reader gets a bag's metadata from :func:`load_metadata` (through
:func:`~robossm_ros.data.bag_messages.open_reader`, or directly for the renderer record), before rosbags
opens the bag, so each gets the same checks: the file's size, no YAML anchors or aliases and a bounded
nesting (:func:`~robossm_ros.data.parsing.load_yaml`), and each field rosbag2 defines of the type the format
gives it (:data:`FIELDS`), the checksums record included. Unknown fields are left alone (a later rosbag2
may add some); no value in the result is larger than its text.
"""
from __future__ import annotations

import reprlib
from pathlib import Path
from typing import Any

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_integrity import CHECKSUM_KEY, recorded_checksums
from robossm_ros.data.parsing import load_yaml

MAX_METADATA_BYTES = 1_000_000
"""Largest metadata.yaml read: rosbag2 writes a few kB (about 1 kB per topic and per storage file); a larger
file is not a bag's, and is refused before it is read."""


class _Count:
    """Spec of a count (messages, the format version): a non-negative integer, never a bool."""


_COUNT = _Count()


class _StrMap:
    """Spec of ``custom_data``: a mapping of string keys to string values (rosbag2's ``map<string, string>``)."""


class _YamlText:
    """Spec of a string that holds YAML text of ``spec`` (offered_qos_profiles before metadata version 9)."""

    def __init__(self, spec: Any) -> None:
        self.spec = spec


_TIME = {"nanoseconds_since_epoch": int}
_DURATION = {"nanoseconds": int}
_QOS_TIME = {"sec": int, "nsec": int}
_QOS = {"history": (str, int), "depth": _COUNT, "reliability": (str, int), "durability": (str, int),
        "deadline": _QOS_TIME, "lifespan": _QOS_TIME, "liveliness": (str, int),
        "liveliness_lease_duration": _QOS_TIME, "avoid_ros_namespace_conventions": bool}
FIELDS = {
    "version": _COUNT,
    "storage_identifier": str,
    "relative_file_paths": [str],
    "starting_time": _TIME,
    "duration": _DURATION,
    "message_count": _COUNT,
    "compression_format": str,
    "compression_mode": str,
    "topics_with_message_count": [{
        "message_count": _COUNT,
        "topic_metadata": {"name": str, "type": str, "serialization_format": str, "type_description_hash": str,
                           "offered_qos_profiles": ([_QOS], _YamlText([_QOS]))}}],
    "files": [{"path": str, "starting_time": _TIME, "duration": _DURATION, "message_count": _COUNT}],
    "custom_data": (_StrMap(), None),
    "ros_distro": str,
}
"""rosbag2_bagfile_information's fields (metadata versions 1-9) and what each may hold: ``int`` an integer
(nanoseconds; never a bool), a count a non-negative one, ``str`` a string, ``bool`` true or false,
``[spec]`` a list of spec, ``{key: spec}`` a mapping whose listed keys (when present) hold their spec,
a tuple any one of its specs, None null. rosbags reads them (and needs the mandatory ones: a missing key is
its error, naming the key); these readers read version, storage_identifier, relative_file_paths,
compression_mode, topics_with_message_count and custom_data."""

_SHOW = reprlib.Repr()
_SHOW.maxstring = _SHOW.maxother = 60  # a value shown in an error: never built whole
_SHOW.maxlist = _SHOW.maxdict = 4


def _describe(spec: Any) -> str:
    if spec is None:
        return "null"
    if spec is int:
        return "an integer"
    if isinstance(spec, _Count):
        return "a non-negative integer"
    if spec is str:
        return "a string"
    if spec is bool:
        return "true or false"
    if isinstance(spec, list):
        return f"a list of {_describe(spec[0]).removeprefix('a ').removeprefix('an ')}s"
    if isinstance(spec, dict):
        return "a mapping"
    if isinstance(spec, _StrMap):
        return "a mapping of key: value strings"
    if isinstance(spec, _YamlText):
        return f"YAML text of {_describe(spec.spec)}"
    return " or ".join(_describe(s) for s in spec)


def _fits_kind(value: Any, spec: Any) -> bool:
    """Whether ``value`` is of the kind (null, number, string, list, mapping) ``spec`` describes: of a
    tuple's alternatives, the one of the value's kind is the one it is checked against."""
    if spec is None:
        return value is None
    if spec in (int, bool) or isinstance(spec, _Count):
        return isinstance(value, int)
    if spec is str or isinstance(spec, _YamlText):
        return isinstance(value, str)
    return isinstance(value, list if isinstance(spec, list) else dict)


def _problem(value: Any, spec: Any, field: str) -> tuple[str, str, str] | None:
    """(field, what it must be, what it is) at the first place where ``value`` does not hold ``spec``, None
    if it holds it everywhere."""
    def wrong(what: Any = spec, at: str = field, got: Any = value) -> tuple[str, str, str]:
        return at, _describe(what), f"{type(got).__name__} {_SHOW.repr(got)}"

    if isinstance(spec, tuple):
        fitting = [s for s in spec if _fits_kind(value, s)]
        return _problem(value, fitting[0], field) if fitting else wrong()
    if spec is None:
        return None if value is None else wrong()
    if spec is int or isinstance(spec, _Count):
        ok = isinstance(value, int) and not isinstance(value, bool) and (spec is int or value >= 0)
        return None if ok else wrong()
    if spec in (str, bool):
        return None if isinstance(value, spec) else wrong()
    if isinstance(spec, list):
        if not isinstance(value, list):
            return wrong()
        return next(filter(None, (_problem(v, spec[0], f"{field}[{i}]") for i, v in enumerate(value))), None)
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            return wrong()
        return next(filter(None, (_problem(value[k], s, f"{field}.{k}") for k, s in spec.items() if k in value)),
                    None)
    if isinstance(spec, _StrMap):
        if not isinstance(value, dict):
            return wrong()
        for k, v in value.items():
            if not isinstance(k, str):
                return wrong(str, f"{field} key {_SHOW.repr(k)}", k)
            if not isinstance(v, str):
                return wrong(str, f"{field}.{k}", v)
        return None
    if isinstance(spec, _YamlText):
        if not isinstance(value, str):
            return wrong()
        if not value.strip():
            return None  # '' is how rosbag2 writes no profiles
        try:
            inner = load_yaml(value)
        except Exception as exc:  # noqa: BLE001 - YAML errors come in many types
            return field, _describe(spec), " ".join(f"{type(exc).__name__}: {exc}".split())
        return _problem(inner, spec.spec, field)
    raise TypeError(f"unknown field spec {spec!r}")


def check_fields(info: dict, path: Path | str) -> None:
    """Raise BagError if a field of the parsed rosbag2_bagfile_information ``info`` is not what
    :data:`FIELDS` allows there, or the checksums record in custom_data is not one.

    Raises:
        BagError: ``"{path}: field 'FIELD' must be WHAT, got TYPE VALUE"``, FIELD the whole way there (e.g.
            ``topics_with_message_count[2].topic_metadata.name``, ``custom_data.robossm_ros.crc32``).
    """
    bad = _problem(info, FIELDS, "")
    if bad is not None:
        field, what, got = bad
        raise BagError(f"{path}: field {field.lstrip('.')!r} must be {what}, got {got}")
    sums = (info.get("custom_data") or {}).get(CHECKSUM_KEY)
    if sums is not None:
        try:
            recorded_checksums(sums)
        except ValueError as exc:
            raise BagError(f"{path}: field 'custom_data.{CHECKSUM_KEY}': {exc}") from None


def load_metadata(bag: Path) -> dict:
    """The checked rosbag2_bagfile_information of the bag directory ``bag``'s metadata.yaml: at most
    MAX_METADATA_BYTES, no anchors or aliases, nested at most MAX_DEPTH levels
    (:func:`~robossm_ros.data.parsing.load_yaml`), each known field of its type (:func:`check_fields`).

    Raises:
        BagError: one line naming the file and what is wrong (unreadable, too large or deep, an anchor or
            alias, not YAML, not a mapping, a field of the wrong type).
    """
    path = bag / "metadata.yaml"
    try:
        size = path.stat().st_size
        if size > MAX_METADATA_BYTES:
            raise ValueError(f"{size} bytes, more than the {MAX_METADATA_BYTES} a metadata.yaml may have")
        doc = load_yaml(path.read_text())
        if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
            raise TypeError("expected a mapping with a rosbag2_bagfile_information mapping")
        info = doc["rosbag2_bagfile_information"]
    except OSError as exc:  # missing, or unreadable (permission denied)
        raise BagError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    except Exception as exc:  # noqa: BLE001 - YAML and decoding errors come in many types
        why = str(exc) if type(exc) is ValueError else f"{type(exc).__name__}: {exc}"
        why = " ".join(why.split())  # one line: YAML errors span several
        raise BagError(f"{path}: not a valid rosbag2 metadata.yaml: {why}") from exc
    check_fields(info, path)
    return info
