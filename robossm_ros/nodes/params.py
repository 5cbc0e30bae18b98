"""The nodes' parameters as data (ROS-free): :class:`ParamSpec`, and policy_node's table and checks.

Every node describes its parameters as a table of :class:`ParamSpec` (name, default, when it may change,
what it does, the range of a number): :mod:`robossm_ros.nodes.declare` declares the table with ROS
descriptors (so ``ros2 param describe`` shows each one's meaning and range) and ``--help`` prints it
(:func:`parameter_usage`). policy_node's table is :func:`parameters` here; sim_bridge_node's is
:mod:`robossm_ros.nodes.sim_bridge_params`. :data:`WHEN` says what each "when" means.

rclpy's own refusals say little ("Wrong parameter type, expected '3' got '4'", "Invalid access to
undeclared parameter(s): []", "Parameter gamma out of range"), so a node checks a request here first
(:func:`request_problem`) and only hands rclpy requests it will accept. :func:`validate_parameter` checks
policy_node's values; :func:`bag_list` turns whatever a user can write for ``prompt_bags`` (``[]``
arrives untyped, as a byte array or not at all) into a list of paths.
"""
from __future__ import annotations

import difflib
import re
import textwrap
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from robossm_ros.data.contract import load_contract
from robossm_ros.data.episode import CAMERAS
from robossm_ros.data.policy_io import MODES
from robossm_ros.nodes.camera import INTERPOLATIONS, check_crop_box

TRANSPORTS = ("raw", "compressed")
RELIABILITIES = ("best_effort", "reliable")
CONTROL_RATE_HZ = (1.0, 1000.0)
"""Accepted control rates: below 1 Hz a robot is not being controlled (at 0.001 Hz the node would be silent
for 1000 s); above 1 kHz no policy step fits."""
DIAGNOSTICS_PERIOD_S = (0.01, 3600.0)
MAX_PROMPT_DEMOS = 64
"""Most demonstrations a prompt holds (bags and live recordings together; a bag listed twice counts twice):
twice the largest prompt the project evaluates (32 demos, ~6,400 steps). It bounds what the node keeps in
memory: without it, a prompt_bags listing one bag 20000 times takes 24 GB."""
MAX_OBS_AGE_S = 3600.0
"""The oldest input an answer may come from: beyond an hour an observation is no robot's present (and
``inf`` would overflow the nanosecond clock)."""
INT64_MAX = 2**63 - 1
"""The largest value of an INTEGER parameter: the upper end of a range that has none of its own."""
UNBOUNDED = float("inf")
"""The upper end of a DOUBLE parameter's range that has none of its own."""

WHEN = {  # when a parameter may change -> (what `ros2 param describe` says, what --help says)
    "start": ("fixed at start-up", "at start-up only"),
    "configure": ("read by configure: settable while unconfigured", "while unconfigured"),
    "episode": ("settable at any time; read when the next episode starts", "any time; next episode"),
    "run": ("settable at any time", "any time"),
}
""""start": fixed for the life of the process (read-only); "configure": read by the lifecycle's configure
transition, so settable only while the node is unconfigured (cleanup, set, configure again); "episode":
read when an episode starts (sim_bridge_node); "run": settable at any time."""

# rcl_interfaces/ParameterType names -> how a user would say them
TYPE_WORDS = {
    "NOT_SET": "no value", "BOOL": "a bool (true/false)", "INTEGER": "an integer (e.g. 5)",
    "DOUBLE": "a double (a number with a decimal point, e.g. 0.5)", "STRING": "a string",
    "BYTE_ARRAY": "a byte array", "BOOL_ARRAY": "a list of bools", "INTEGER_ARRAY": "a list of integers",
    "DOUBLE_ARRAY": "a list of doubles", "STRING_ARRAY": "a list of strings",
}


def value_type_name(value) -> str:
    """The rcl_interfaces/ParameterType name of a parameter whose default is ``value`` (an empty list is a
    list of strings: prompt_bags)."""
    if isinstance(value, (list, tuple)):
        return {bool: "BOOL_ARRAY", int: "INTEGER_ARRAY", float: "DOUBLE_ARRAY"}.get(
            type(value[0]) if value else str, "STRING_ARRAY")
    return {bool: "BOOL", int: "INTEGER", float: "DOUBLE", str: "STRING"}.get(type(value), "NOT_SET")


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of a node."""

    name: str
    default: Any
    when: str  # a key of WHEN
    description: str
    dynamic_typing: bool = False
    bounds: tuple[float, float] | None = None
    """The closed interval an INTEGER or DOUBLE parameter's descriptor declares (rclpy refuses values
    outside it); the node's own check may refuse more (an open end, a gap)."""

    def __post_init__(self) -> None:
        if self.when not in WHEN:
            raise ValueError(f"parameter {self.name}: when must be one of {tuple(WHEN)}, got {self.when!r}")
        if self.bounds is not None and (self.type_name not in ("INTEGER", "DOUBLE")
                                       or not self.bounds[0] <= self.default <= self.bounds[1]):
            raise ValueError(f"parameter {self.name}: bounds need an INTEGER or DOUBLE default within them, "
                             f"got {self.default!r} and {self.bounds}")

    @property
    def type_name(self) -> str:
        """The rcl_interfaces/ParameterType name of its values (prompt_bags: STRING_ARRAY, though it accepts
        any type so that an untyped ``[]`` arrives)."""
        return value_type_name(self.default)

    @property
    def read_only(self) -> bool:
        """Fixed at start-up: its descriptor says so, and rclpy refuses every change."""
        return self.when == "start"

    def outside_range(self, value) -> bool:
        """Whether rclpy's range check refuses ``value`` (a value of another type meets its type check first)."""
        if self.bounds is None or value_type_name(value) != self.type_name:
            return False
        return not self.bounds[0] <= value <= self.bounds[1]  # NaN is outside


@lru_cache(maxsize=1)
def parameters() -> tuple[ParamSpec, ...]:
    """Every parameter of policy_node, in the order ``--help`` lists them."""
    c = load_contract()
    specs = [
        ParamSpec("autostart", True, "start",
                  "walk through configure and activate at start-up (a failed configure then ends the process "
                  "with exit code 2 and the reason); false: stay unconfigured until ~/change_state"),
        ParamSpec("checkpoint", "", "configure",
                  "RoboSSM or ICRT checkpoint: its directory (model.safetensors + config.json) or pretrained:NAME; "
                  "its image size is the cameras' (no parameter sets it)"),
        ParamSpec("device", "cpu", "configure", "torch device: cpu, cuda, cuda:N, mps"),
        ParamSpec("mode", "realtime", "configure",
                  "realtime (a control_rate_hz timer answers the freshest observation) or lockstep (each "
                  "observation triple with one stamp answered once)"),
        ParamSpec("torch_threads", 1, "configure", "torch intra-op threads (0 = torch's default)",
                  bounds=(0, INT64_MAX)),
        ParamSpec("compile", False, "configure", "torch.compile the prefill scan (RoboSSM)"),
        ParamSpec("compile_step", False, "configure", "torch.compile the control step, at configure"),
        ParamSpec("proprio_joint_names", list(c.joint_names), "configure",
                  "the robot's joint name for each of the checkpoint's 9 proprio joints, in the checkpoint's "
                  "order (7 arm joints, 2 gripper fingers); other joints in joint_states are ignored"),
        *[spec for cam in CAMERAS for spec in (
            ParamSpec(f"{cam}.transport", "raw", "configure",
                      f"raw: sensor_msgs/Image on camera/{cam}/image_raw (rgb8, bgr8, rgba8, bgra8); compressed: "
                      f"sensor_msgs/CompressedImage (JPEG or PNG) on camera/{cam}/image_raw/compressed"),
            ParamSpec(f"{cam}.reliability", "best_effort", "configure",
                      "QoS of the camera subscription: best_effort (sensor data: matches every publisher) or "
                      "reliable (the publisher must be reliable too; needed for raw frames larger than Fast "
                      "DDS's 512 KB shared-memory segment, e.g. 640x480 rgb8, which best effort loses between "
                      "processes)"),
            ParamSpec(f"{cam}.crop_box", [0, 0, 0, 0], "configure",
                      "[x, y, width, height] in source pixels, cropped before resizing; [0, 0, 0, 0]: the largest "
                      "centred box with the checkpoint's aspect ratio"),
            ParamSpec(f"{cam}.interpolation", "area", "configure",
                      f"resize filter, one of {', '.join(INTERPOLATIONS)} (area: the mean over each pixel's "
                      f"footprint)"))],
        ParamSpec("prompt_bags", [], "run", "bag files, directories of bags or globs (a list of strings); "
                  "a list extending the current one prefills only the added bags; at most "
                  f"{MAX_PROMPT_DEMOS} demonstrations in all (live recordings included)", dynamic_typing=True),
        ParamSpec("instruction", "", "run",
                  "task instruction for language-conditioned checkpoints (w/ lang, MTL); empty: the first "
                  "prompt bag's"),
        ParamSpec("gamma", 0.0, "run", "test-time beta-scaling, in (0, 1]; 0: the checkpoint's own (its "
                  "extra.test_gamma, 1 where it records none)", bounds=(0.0, 1.0)),
        ParamSpec("control_rate_hz", float(c.control_rate_hz), "run", "realtime control rate, in [1, 1000] Hz",
                  bounds=CONTROL_RATE_HZ),
        ParamSpec("max_obs_age_s", 0.5, "run", f"realtime: no action from an input older than this (s, at most "
                  f"{MAX_OBS_AGE_S:g})", bounds=(0.0, MAX_OBS_AGE_S)),
        ParamSpec("record_max_steps", 5000, "run", "cap on a live recording, in control steps",
                  bounds=(1, INT64_MAX)),
        ParamSpec("diagnostics_period_s", 1.0, "run", "diagnostics period, in [0.01, 3600] s",
                  bounds=DIAGNOSTICS_PERIOD_S),
    ]
    return tuple(specs)


def parameter_usage(node: str, specs: Iterable[ParamSpec]) -> str:
    """The parameter part of ``<node> --help``: each parameter's default, when it can be set, what it does."""
    lines = [f"parameters of {node} (default; when it can be set):"]
    for p in specs:
        default = repr(p.default) if not isinstance(p.default, bool) else str(p.default).lower()
        lines.append(f"  {p.name} ({default}; {WHEN[p.when][1]})")
        lines += textwrap.wrap(p.description, 100, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(lines)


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


def one_of(name: str, value, choices: tuple) -> str | None:
    """The refusal of a ``value`` for ``name`` that is none of ``choices``, or None."""
    return None if value in choices else f"{name} must be one of {choices}, got {value!r}"


def raised(check: Callable[[Any], Any], value, template: str = "{}") -> str | None:
    """The reason ``check(value)`` refuses ``value`` (its ValueError's text, put into ``template``), or None."""
    try:
        check(value)
    except ValueError as exc:
        return template.format(exc)
    return None


def validate_parameter(name: str, value) -> str | None:
    """Why ``value`` is not acceptable for parameter ``name`` (None if it is). ROS-free; tested."""
    if name == "checkpoint" and not value:
        return "checkpoint must name a checkpoint (its directory, or pretrained:NAME)"
    if name == "control_rate_hz" and not (_number(value) and CONTROL_RATE_HZ[0] <= value <= CONTROL_RATE_HZ[1]):
        return f"control_rate_hz must be in [{CONTROL_RATE_HZ[0]:g}, {CONTROL_RATE_HZ[1]:g}] Hz, got {value!r}"
    if name == "gamma" and not (_number(value) and 0 <= value <= 1):
        return f"gamma (beta-scaling) must be in (0, 1], got {value!r} (0: the checkpoint's own)"
    if name == "max_obs_age_s" and not (_number(value) and 0 < value <= MAX_OBS_AGE_S):
        return f"max_obs_age_s must be in (0, {MAX_OBS_AGE_S:g}] s, got {value!r}"
    if name == "mode":
        return one_of(name, value, MODES)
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
        return raised(bag_list, value)
    if name.endswith(".transport"):
        return one_of(name, value, TRANSPORTS)
    if name.endswith(".reliability"):
        return one_of(name, value, RELIABILITIES)
    if name.endswith(".interpolation"):
        return one_of(name, value, INTERPOLATIONS)
    if name.endswith(".crop_box"):
        return raised(check_crop_box, value, f"{name}: {{}}")
    if name == "proprio_joint_names" and not (
            isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)):
        return f"proprio_joint_names must be a list of strings (joint names), got {value!r}"
    return None


def undeclared_overrides(overrides: Iterable[str], declared: Iterable[str], node: str = "policy_node") -> str | None:
    """The start-up warning for parameter overrides (``-p NAME:=VALUE``, a params file) that name none of
    the node's parameters, or None. rclpy keeps such an override without a word: a typo (``gama:=0.5``)
    would leave the parameter at its default silently.

    Args:
        overrides: the names the node was given values for.
        declared: the names of its parameters.
        node: the node's name, for the message.
    """
    declared = sorted(declared)
    unknown = sorted(set(overrides) - set(declared))
    if not unknown:
        return None
    named = []
    for name in unknown:
        close = difflib.get_close_matches(name, declared, n=1)
        named.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
    return f"{node} has no parameter(s) {', '.join(named)}: ignored; its parameters are {declared}"


def override_parse_problem(rcl_message: str, types: Mapping[str, str]) -> str:
    """One line for rcl's refusal of the start-up arguments (rclpy.init raises RCLError, e.g. for
    ``-p prompt_bags:=[a,1]``: "Sequence should be of same type"), naming the parameter and its type.

    Args:
        rcl_message: the RCLError's text.
        types: parameter name -> its rcl_interfaces/ParameterType name (see :func:`value_type_name`).
    """
    rule = re.search(r"parameter override rule: '(?:-p |--param )?([^']*)'", rcl_message)
    error = re.search(r"Error: (.*?)(?: at line_num| at /|$)", rcl_message)
    why = error.group(1).strip().rstrip(",.") if error else " ".join(rcl_message.split(", at /")[0].split())
    if rule is None:
        return f"cannot parse the ROS arguments: {why}"
    text = rule.group(1)
    name = text.split(":=")[0].rsplit(":", 1)[-1]  # `-p node_name:param:=value` names a node too
    out = f"cannot parse the parameter override {text!r} ({why})"
    want = types.get(name)
    if want is None:
        return out
    out += f": {name} must be {TYPE_WORDS.get(want, want)}"
    if want == "STRING_ARRAY":
        out += f", e.g. -p \"{name}:=['first', 'second']\" (quote an item that reads as a number or bool)"
    return out


def request_problem(params: Iterable[tuple[str, str, Any]], declared: Mapping[str, tuple[str | None, bool]],
                    node: str = "policy_node",
                    validate: Callable[[str, Any], str | None] = validate_parameter) -> str | None:
    """Why a parameter request must be refused before rclpy sees it (None: let it through).

    Args:
        params: (name, type name as in rcl_interfaces/ParameterType, value) per requested parameter.
        declared: name -> (declared type name, or None when any type is accepted; read-only: False, True
            (fixed at start-up) or a string saying why it cannot be changed now).
        node: the node's name, for the messages.
        validate: the node's value check (name, value) -> reason or None.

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
            why = read_only if isinstance(read_only, str) else f"fixed at start-up: restart {node} to change it"
            problems.append(f"{name} is read-only ({why})")
        elif want is not None and type_name != want:
            problems.append(f"{name} must be {TYPE_WORDS.get(want, want)}, got {TYPE_WORDS.get(type_name, type_name)}"
                            f" {value!r}" + (" (write 1.0, not 1)" if (want, type_name) == ("DOUBLE", "INTEGER")
                                             else ""))
        else:
            bad = validate(name, value)
            if bad:
                problems.append(bad)
    return "; ".join(problems) or None
