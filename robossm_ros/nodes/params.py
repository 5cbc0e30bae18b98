"""policy_node's parameters: what each accepts, and a reason that names it when it is refused (ROS-free).

rclpy's own refusals say little ("Wrong parameter type, expected '3' got '4'", "Invalid access to
undeclared parameter(s): []"), so the node checks a request here first (:func:`request_problem`) and
only hands rclpy requests it will accept. :func:`validate_parameter` checks values; :func:`bag_list`
turns whatever a user can write for ``prompt_bags`` (``[]`` arrives untyped, as a byte array or not at
all) into a list of paths.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

MODES = ("realtime", "lockstep")
CONTROL_RATE_HZ = (1.0, 1000.0)
"""Accepted control rates: below 1 Hz a robot is not being controlled (0.001 Hz used to be accepted: the
node went silent for 1000 s); above 1 kHz no policy step fits."""
DIAGNOSTICS_PERIOD_S = (0.01, 3600.0)

# rcl_interfaces/ParameterType names -> how a user would say them
TYPE_WORDS = {
    "NOT_SET": "no value", "BOOL": "a bool (true/false)", "INTEGER": "an integer (e.g. 5)",
    "DOUBLE": "a double (a number with a decimal point, e.g. 0.5)", "STRING": "a string",
    "BYTE_ARRAY": "a byte array", "BOOL_ARRAY": "a list of bools", "INTEGER_ARRAY": "a list of integers",
    "DOUBLE_ARRAY": "a list of doubles", "STRING_ARRAY": "a list of strings",
}


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def bag_list(value) -> list[str]:
    """``prompt_bags`` as a list of sources: None / empty (of any array type) -> [], a string -> [it].

    Raises:
        ValueError: anything else than strings (names the parameter and what it expects).
    """
    if value is None:
        return []
    if isinstance(value, str):
        return [value] if value.strip() else []
    try:
        items = list(value)
    except TypeError:
        items = None
    if items is None or not all(isinstance(v, str) for v in items):
        raise ValueError(f"prompt_bags must be a list of strings (bag paths, directories of bags or globs), "
                         f"got {value!r}")
    return [v for v in items if v.strip()]


def validate_parameter(name: str, value) -> str | None:
    """Why ``value`` is not acceptable for parameter ``name`` (None if it is). ROS-free; tested."""
    if name == "checkpoint" and not value:
        return "checkpoint must name a checkpoint (a .safetensors file or its directory)"
    if name == "control_rate_hz" and not (_number(value) and CONTROL_RATE_HZ[0] <= value <= CONTROL_RATE_HZ[1]):
        return f"control_rate_hz must be in [{CONTROL_RATE_HZ[0]:g}, {CONTROL_RATE_HZ[1]:g}] Hz, got {value!r}"
    if name == "gamma" and not (_number(value) and 0 < value <= 1):
        return f"gamma (beta-scaling) must be in (0, 1], got {value!r}"
    if name == "max_obs_age_s" and not (_number(value) and value > 0):
        return f"max_obs_age_s must be > 0, got {value!r}"
    if name == "mode" and value not in MODES:
        return f"mode must be one of {MODES}, got {value!r}"
    if name == "torch_threads" and not (isinstance(value, int) and value >= 0):
        return f"torch_threads must be an int >= 0 (0 = torch's default), got {value!r}"
    if name == "record_max_steps" and not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
        return f"record_max_steps must be an int > 0, got {value!r}"
    if name == "diagnostics_period_s" and not (
            _number(value) and DIAGNOSTICS_PERIOD_S[0] <= value <= DIAGNOSTICS_PERIOD_S[1]):
        return (f"diagnostics_period_s must be in [{DIAGNOSTICS_PERIOD_S[0]:g}, {DIAGNOSTICS_PERIOD_S[1]:g}] s, "
                f"got {value!r}")
    if name == "device" and not (isinstance(value, str) and value.split(":")[0] in ("cpu", "cuda", "mps")):
        return f"device must be cpu, cuda, cuda:N or mps, got {value!r}"
    if name == "prompt_bags":
        try:
            bag_list(value)
        except ValueError as exc:
            return str(exc)
    return None


def request_problem(params: Iterable[tuple[str, str, Any]], declared: Mapping[str, tuple[str | None, bool]],
                    node: str = "policy_node") -> str | None:
    """Why a parameter request must be refused before rclpy sees it (None: let it through).

    Args:
        params: (name, type name as in rcl_interfaces/ParameterType, value) per requested parameter.
        declared: name -> (declared type name, or None when any type is accepted; read-only).
        node: the node's name, for the messages.

    Returns:
        a reason naming every offending parameter and what it expects.
    """
    params = list(params)
    unknown = [n for n, _, _ in params if n not in declared]
    if unknown:
        return (f"{node} has no parameter(s) {unknown}; it has: {sorted(declared)}")
    problems = []
    for name, type_name, value in params:
        want, read_only = declared[name]
        if read_only:
            problems.append(f"{name} is read-only (fixed at start-up: restart {node} to change it)")
        elif want is not None and type_name != want:
            problems.append(f"{name} must be {TYPE_WORDS.get(want, want)}, got {TYPE_WORDS.get(type_name, type_name)}"
                            f" {value!r}" + (" (write 1.0, not 1)" if (want, type_name) == ("DOUBLE", "INTEGER")
                                             else ""))
        else:
            bad = validate_parameter(name, value)
            if bad:
                problems.append(bad)
    return "; ".join(problems) or None
