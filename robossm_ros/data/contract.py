"""The wire contract (msg_specs/topics.yaml + DemoInfo.msg) as Python objects.

Topic names, message types and joint/action names live in ``msg_specs/`` only; the bag reader and
writer, the nodes and the docs all read them from there. :class:`TopicMap` is how one particular
bag (or robot) names those streams: by default the contract's names, overridable by the caller
because bags recorded elsewhere (``ros2 bag record`` on a real robot) use their own topic names.

Names read by name follow one rule, :func:`duplicate_names_problem`: a list that names an entry its reader
takes more than once is refused, whatever the copies hold (see there).
"""
from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from robossm_ros.data.episode import ACTION_NAMES, PROPRIO_DIM
from robossm_ros.resources import share_dir

# Roles a bag's streams play, in the order they are documented in topics.yaml.
ROLES = ("agentview_image", "wrist_image", "joint_states", "action", "demo_info", "object_poses")
IMAGE_ROLES = ("agentview_image", "wrist_image")
# Roles every demonstration bag must have; the others are optional (foreign bags lack them).
REQUIRED_ROLES = ("agentview_image", "wrist_image", "joint_states", "action")
OPTIONAL_ROLES = ("demo_info", "object_poses")
# object_poses is training-only simulator ground truth: never a policy input, never published live.
OBJECT_POSES_TYPE = "tf2_msgs/msg/TFMessage"


def duplicates(names: Iterable[str], among: Iterable[str] | None = None) -> dict[str, list[int]]:
    """Each name listed more than once in ``names`` -> the entries (indices) that list it, in the order the
    names first appear; with ``among``, only the names in ``among``."""
    names = list(names)
    if len(set(names)) == len(names):  # the common case, checked per message: no dictionary of lists
        return {}
    entries: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        entries.setdefault(name, []).append(i)
    wanted = None if among is None else set(among)
    return {n: e for n, e in entries.items() if len(e) > 1 and (wanted is None or n in wanted)}


def duplicate_names_problem(names: Sequence[str], among: Iterable[str] | None = None,
                            field_name: str = "name") -> str | None:
    """The one rule for duplicated names, applied by every reader of a name list: the joint names of a
    sensor_msgs/JointState (joint_states and the action, in a bag and live, with the contract's names or a
    robot's own), an object_poses TFMessage's child_frame_ids. A list that names an entry its reader takes
    (``among``; default every entry) more than once is refused, whatever the copies hold, equal ones
    included: which copy is meant cannot be known, and a first-copy reader and a last-copy reader would
    disagree. Entries the reader ignores (a robot's other joints) are not checked.

    Returns:
        None if the list names each such entry once, else the problem in one line, e.g. ``field 'name' lists
        'panda_joint2' twice (entries 1 and 9); each may be listed once (which copy is meant cannot be
        known)``; the caller puts where it is (bag, topic, message) before it.
    """
    dup = duplicates(names, among)
    if not dup:
        return None
    listed = ", ".join(f"{n!r} " + ("twice" if len(e) == 2 else f"{len(e)} times")
                       + f" (entries {', '.join(map(str, e[:-1]))} and {e[-1]})" for n, e in dup.items())
    return f"field {field_name!r} lists {listed}; each may be listed once (which copy is meant cannot be known)"


@dataclass(frozen=True)
class TopicSpec:
    """One entry of ``topics:`` in topics.yaml."""

    role: str
    name: str  # relative topic name, e.g. "camera/agentview/image_raw"
    type: str  # ROS 2 type, e.g. "sensor_msgs/msg/Image"
    encoding: str | None = None  # images only, e.g. "rgb8"


@dataclass(frozen=True)
class Contract:
    """Everything topics.yaml and DemoInfo.msg say, validated."""

    control_rate_hz: float
    topics: dict[str, TopicSpec]  # role -> spec
    joint_names: tuple[str, ...]  # 7 arm joints then 2 fingers: JointState.position order
    action_names: tuple[str, ...]  # dx .. gripper: JointState.name of the action topic
    demo_info_type: str  # "robossm_ros_msgs/msg/DemoInfo"
    demo_info_msgdef: str  # text of DemoInfo.msg, for the rosbags typestore
    source: Path  # the msg_specs directory it was loaded from
    object_poses_frame: str = "world"  # header.frame_id of every object_poses transform

    @property
    def period_ns(self) -> int:
        """Nanoseconds between two control steps (50_000_000 at 20 Hz)."""
        return int(round(1e9 / self.control_rate_hz))


def _fail(path: Path, what: str) -> ValueError:
    return ValueError(f"{path}: {what}")


def _parse(spec_dir: Path) -> Contract:
    path = spec_dir / "topics.yaml"
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise _fail(path, f"cannot read the wire contract: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("topics"), dict):
        raise _fail(path, "expected a mapping with a 'topics:' mapping")
    rate = doc.get("control_rate_hz")
    if not isinstance(rate, (int, float)) or rate <= 0:
        raise _fail(path, f"control_rate_hz must be a positive number, got {rate!r}")
    missing = [r for r in ROLES if r not in doc["topics"]]
    if missing:
        raise _fail(path, f"topics: missing roles {missing}; expected all of {list(ROLES)}")
    topics = {}
    for role in ROLES:
        entry = doc["topics"][role]
        if not isinstance(entry, dict) or not entry.get("name") or not entry.get("type"):
            raise _fail(path, f"topics.{role} needs 'name' and 'type', got {entry!r}")
        if str(entry["name"]).startswith("/"):
            raise _fail(path, f"topics.{role}.name must be relative (no leading '/') so namespaces "
                              f"and remapping work, got {entry['name']!r}")
        topics[role] = TopicSpec(role, str(entry["name"]), str(entry["type"]), entry.get("encoding"))
    for role in IMAGE_ROLES:
        if topics[role].encoding != "rgb8":
            raise _fail(path, f"topics.{role}.encoding must be 'rgb8', got {topics[role].encoding!r}")
    joint_names = tuple(doc["topics"]["joint_states"].get("joint_names") or ())
    if len(joint_names) != PROPRIO_DIM:
        raise _fail(path, f"topics.joint_states.joint_names must list {PROPRIO_DIM} names "
                          f"(7 arm joints + 2 fingers), got {len(joint_names)}")
    action_names = tuple(doc["topics"]["action"].get("action_names") or ())
    if action_names != ACTION_NAMES:
        # episode.py's ACTION_NAMES is the in-memory order; the wire must agree with it.
        raise _fail(path, f"topics.action.action_names must be {list(ACTION_NAMES)} "
                          f"(robossm_ros.data.episode.ACTION_NAMES), got {list(action_names)}")
    if topics["object_poses"].type != OBJECT_POSES_TYPE:
        raise _fail(path, f"topics.object_poses.type must be {OBJECT_POSES_TYPE!r}, "
                          f"got {topics['object_poses'].type!r}")
    frame = doc["topics"]["object_poses"].get("frame_id")
    if not isinstance(frame, str) or not frame:
        raise _fail(path, f"topics.object_poses.frame_id must be a non-empty frame name, got {frame!r}")
    msg_file = doc["topics"]["demo_info"].get("msg_file")
    if not msg_file:
        raise _fail(path, "topics.demo_info.msg_file must name the DemoInfo .msg file")
    msg_path = spec_dir / msg_file
    try:
        msgdef = msg_path.read_text()
    except OSError as exc:
        raise _fail(msg_path, f"cannot read the demo_info message definition: {exc}") from exc
    return Contract(float(rate), topics, joint_names, action_names, topics["demo_info"].type,
                    msgdef, spec_dir, frame)


@functools.lru_cache(maxsize=None)
def _load_cached(spec_dir: str) -> Contract:
    return _parse(Path(spec_dir))


def load_contract(spec_dir: str | Path | None = None) -> Contract:
    """Load (and cache) the wire contract.

    Args:
        spec_dir: a msg_specs directory; default: the package's own (``share_dir("msg_specs")``).

    Returns:
        The parsed :class:`Contract`.

    Raises:
        FileNotFoundError: msg_specs not found.
        ValueError: naming the file and the field that does not match what the code expects.
    """
    path = Path(spec_dir) if spec_dir is not None else share_dir("msg_specs")
    return _load_cached(str(path.resolve()))


def _contract_name(role: str) -> Any:
    return field(default_factory=lambda: load_contract().topics[role].name)


@dataclass
class TopicMap:
    """How one bag (or robot) names the contract's streams.

    Defaults are the contract's names. Relative names are resolved under ``namespace`` (root by
    default), which is what ``ros2 bag record`` stores: a node in the root namespace publishing
    ``joint_states`` is recorded as ``/joint_states``.
    """

    agentview_image: str = _contract_name("agentview_image")
    """Topic of the agentview (scene) camera, sensor_msgs/Image rgb8."""
    wrist_image: str = _contract_name("wrist_image")
    """Topic of the wrist (eye-in-hand) camera, sensor_msgs/Image rgb8."""
    joint_states: str = _contract_name("joint_states")
    """Topic of sensor_msgs/JointState with the 7 arm joints and 2 finger positions."""
    action: str = _contract_name("action")
    """Topic of the 7-D action as sensor_msgs/JointState (name = action names, position = values)."""
    demo_info: str = _contract_name("demo_info")
    """Topic of the latched DemoInfo message (optional in bags; generated bags always have it)."""
    object_poses: str = _contract_name("object_poses")
    """Topic of tf2_msgs/TFMessage with every object's world pose per step (training-only, optional)."""
    namespace: str = "/"
    """Namespace that relative names resolve under, e.g. "/robot1"."""
    joint_names: tuple[str, ...] = field(default_factory=lambda: load_contract().joint_names)
    """JointState names to pick, in proprio order (a real robot may name its joints differently)."""
    action_names: tuple[str, ...] = field(default_factory=lambda: load_contract().action_names)
    """JointState names of the action components, in ACTION_NAMES order."""

    def __post_init__(self) -> None:
        for role in ROLES:
            name = getattr(self, role)
            if not isinstance(name, str) or not name.strip("/") or " " in name:
                raise ValueError(f"TopicMap.{role} must be a non-empty topic name, got {name!r}")
        if not self.namespace.startswith("/"):
            raise ValueError(f"TopicMap.namespace must be absolute (start with '/'), got {self.namespace!r}")
        resolved = [self.resolve(r) for r in ROLES]
        if len(set(resolved)) != len(resolved):
            raise ValueError(f"TopicMap: two roles share a topic: {dict(zip(ROLES, resolved))}")
        self.joint_names = tuple(self.joint_names)
        self.action_names = tuple(self.action_names)
        for what, names, n in (("joint_names", self.joint_names, PROPRIO_DIM),
                               ("action_names", self.action_names, len(ACTION_NAMES))):
            repeated = list(duplicates(names))
            if len(names) != n or repeated:
                raise ValueError(f"TopicMap.{what} must be {n} distinct names, got {names}"
                                 + (f" ({repeated} listed more than once)" if repeated else ""))

    def resolve(self, role: str) -> str:
        """Fully qualified topic name of ``role`` (what rosbag2 stores), e.g. ``/joint_states``."""
        if role not in ROLES:
            raise KeyError(f"unknown role {role!r}; expected one of {list(ROLES)}")
        name = getattr(self, role)
        if name.startswith("/"):
            return name
        return self.namespace.rstrip("/") + "/" + name

    def resolved(self) -> dict[str, str]:
        """role -> fully qualified topic name, for every role."""
        return {r: self.resolve(r) for r in ROLES}

    @classmethod
    def from_overrides(cls, overrides: list[str] | dict[str, str] | None = None, **kwargs: Any) -> "TopicMap":
        """Build from ``["role=topic", ...]`` (the CLI's ``--topic`` flags) or a dict.

        Raises:
            ValueError: an entry is not ``role=topic`` or names an unknown role.
        """
        items = dict(kwargs)
        pairs = overrides.items() if isinstance(overrides, dict) else [
            tuple(o.split("=", 1)) if "=" in o else (o, None) for o in (overrides or [])]
        for role, topic in pairs:
            if topic is None:
                raise ValueError(f"topic override {role!r}: expected ROLE=TOPIC, e.g. wrist_image=/hand/image")
            if role not in ROLES and role != "namespace":
                raise ValueError(f"topic override {role}={topic}: unknown role {role!r}; "
                                 f"expected one of {list(ROLES)} or namespace")
            items[role] = topic
        return cls(**items)
