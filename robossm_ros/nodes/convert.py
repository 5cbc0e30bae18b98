"""The one place where ROS messages become numpy arrays and back.

Every node converts through these functions so the wire contract (msg_specs/topics.yaml) is applied
in exactly one way: images are sensor_msgs/Image rgb8, upright, (H, W, 3) uint8; joint states are
sensor_msgs/JointState matched *by name* (a robot may publish its joints in any order, with extra
joints; a message naming a joint that is read twice is refused, as the bag reader refuses it); the action
is a sensor_msgs/JointState whose names are the action names and whose header.stamp is the stamp of the
observation it answers.

A robot's own cameras and joints (policy_node): :func:`camera_msg_to_array` decodes a sensor_msgs/Image
in rgb8, bgr8, rgba8 or bgra8, or a JPEG/PNG sensor_msgs/CompressedImage, of any size, and fits it to the
checkpoint's image (crop and resize: :mod:`robossm_ros.nodes.camera`); :func:`proprio_joint_names`
checks the mapping from the robot's joint names to the checkpoint's proprio order, and
:func:`joint_state_to_arrays` applies it.

A malformed message raises :class:`ConversionError` naming the topic, the field and what was
expected (:class:`UnsupportedEncodingError` for an encoding or format that is not decoded at all).
Callers log it and drop the message; a node never dies of one bad message.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import CompressedImage, Image, JointState

from robossm_ros.data.episode import ACTION_DIM, JOINT_DIM, MAX_ABS_VALUE
from robossm_ros.data.contract import duplicate_names_problem, duplicates, load_contract
from robossm_ros.nodes.camera import CameraFit, FrameError, UnsupportedEncoding

NS_PER_S = 1_000_000_000


class ConversionError(ValueError):
    """A message that does not meet the wire contract (the message says topic, field, expected)."""


class UnsupportedEncodingError(ConversionError):
    """An image encoding or compressed format that is not decoded (the message names it)."""


@dataclass(frozen=True)
class WireContract:
    """The parts of the wire contract the nodes convert by (topic names are relative). Its control rate is
    read from :func:`robossm_ros.data.contract.load_contract` where it is a default: each node's
    ``control_rate_hz`` parameter."""

    agentview_topic: str
    wrist_topic: str
    joint_states_topic: str
    action_topic: str
    image_encoding: str
    joint_names: tuple[str, ...]  # 7 arm joints then 2 gripper fingers
    action_names: tuple[str, ...]  # 7 action components


@lru_cache(maxsize=1)
def wire_contract() -> WireContract:
    """The wire contract of msg_specs/topics.yaml, as loaded by :mod:`robossm_ros.data.contract`.

    Raises:
        ValueError: naming the file and the key that is missing or wrong.
    """
    c = load_contract()
    t = c.topics
    return WireContract(
        agentview_topic=t["agentview_image"].name, wrist_topic=t["wrist_image"].name,
        joint_states_topic=t["joint_states"].name, action_topic=t["action"].name,
        image_encoding=t["agentview_image"].encoding, joint_names=c.joint_names,
        action_names=c.action_names)


# --------------------------------------------------------------------------------------------- stamps
def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> int nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """int nanoseconds (>= 0) -> builtin_interfaces/Time."""
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"stamp must be >= 0 ns, got {ns}")
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


# --------------------------------------------------------------------------------------------- images
def image_to_array(msg: Image, topic: str, expect_hw: tuple[int, int] | None = None) -> np.ndarray:
    """sensor_msgs/Image rgb8 -> (H, W, 3) uint8 (a copy, so the message buffer can be reused).

    Rows may be padded (step > 3 * W), as the Image contract allows; the padding is dropped.

    Args:
        msg: the message.
        topic: its topic, for the error message.
        expect_hw: if given, the (H, W) the consumer needs (e.g. the policy's image size).

    Raises:
        ConversionError: wrong encoding, size, step or data length.
    """
    enc = wire_contract().image_encoding
    if msg.encoding != enc:
        raise ConversionError(f"{topic}: field 'encoding' must be {enc!r}, got {msg.encoding!r}")
    h, w = int(msg.height), int(msg.width)
    if h <= 0 or w <= 0:
        raise ConversionError(f"{topic}: fields 'height'/'width' must be > 0, got {h}x{w}")
    if expect_hw is not None and (h, w) != tuple(expect_hw):
        raise ConversionError(f"{topic}: image size must be {expect_hw[0]}x{expect_hw[1]} (HxW), got {h}x{w}")
    step = int(msg.step)
    if step < 3 * w:
        raise ConversionError(f"{topic}: field 'step' must be >= 3*width = {3 * w}, got {step}")
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size != step * h:
        raise ConversionError(f"{topic}: field 'data' must hold step*height = {step * h} bytes, got {data.size}")
    rows = data.reshape(h, step)[:, : 3 * w]  # (H, 3W), padding dropped
    return rows.reshape(h, w, 3).copy()


def camera_msg_to_array(msg: Image | CompressedImage, topic: str, fit: CameraFit) -> np.ndarray:
    """A robot camera's frame -> the checkpoint's (H, W, 3) uint8 RGB image (a new array).

    ``msg`` is a sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8; rows may be padded) or a
    sensor_msgs/CompressedImage (JPEG or PNG) of any size; ``fit`` crops and resizes it.

    Raises:
        UnsupportedEncodingError: another encoding or format (the message names it);
        ConversionError: inconsistent sizes or data, undecodable bytes, a crop box outside the frame.
    """
    try:
        if isinstance(msg, CompressedImage):
            return fit.from_compressed(msg.data, msg.format)
        return fit.from_raw(msg.data, msg.height, msg.width, msg.step, msg.encoding)
    except UnsupportedEncoding as exc:
        raise UnsupportedEncodingError(f"{topic}: {exc}") from None
    except FrameError as exc:
        raise ConversionError(f"{topic}: {exc}") from None


def array_to_image(img: np.ndarray, stamp_ns: int, frame_id: str = "") -> Image:
    """(H, W, 3) uint8 upright RGB -> sensor_msgs/Image rgb8 (step = 3 * W).

    Raises:
        ValueError: if ``img`` is not (H, W, 3) uint8.
    """
    if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8, got {getattr(img, 'dtype', type(img))} "
                         f"{getattr(img, 'shape', '')}")
    h, w, _ = img.shape
    msg = Image()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = h, w
    msg.encoding = wire_contract().image_encoding
    msg.is_bigendian = 0
    msg.step = 3 * w
    msg.data = np.ascontiguousarray(img).tobytes()  # bytes: ~50x faster to assign than an ndarray
    return msg


# ------------------------------------------------------------------------------------- joint states
def _by_name(msg: JointState, topic: str, names: tuple[str, ...]) -> np.ndarray:
    """Values of ``msg.position`` for ``names`` (in that order) -> float64 array."""
    n_name, n_pos = len(msg.name), len(msg.position)
    if n_pos != n_name:
        raise ConversionError(f"{topic}: field 'position' must have one value per name "
                              f"({n_name} names), got {n_pos} values")
    index = {name: i for i, name in enumerate(msg.name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ConversionError(f"{topic}: field 'name' lacks {missing}; expected all of {list(names)} "
                              f"(the message has {list(msg.name)[:20]})")
    repeated = duplicate_names_problem(msg.name, names) if len(index) != n_name else None
    if repeated:  # the index would hold the last copy; one rule with the bag reader: refuse
        raise ConversionError(f"{topic}: {repeated}")
    pos = np.frombuffer(msg.position, dtype=np.float64) if n_pos else np.zeros(0)
    out = pos[[index[n] for n in names]].astype(np.float64)
    if not np.all(np.isfinite(out)):
        bad = [n for n, v in zip(names, out) if not math.isfinite(v)]
        raise ConversionError(f"{topic}: field 'position' must be finite, got non-finite values for {bad}")
    if np.any(np.abs(out) > MAX_ABS_VALUE):  # the bound a bag's values have (Episode.validate): one rule
        bad = {n: float(v) for n, v in zip(names, out) if abs(v) > MAX_ABS_VALUE}
        raise ConversionError(f"{topic}: field 'position' must be at most {MAX_ABS_VALUE:g} in magnitude, got {bad}")
    return out


def proprio_joint_names(names) -> tuple[str, ...]:
    """Check ``proprio_joint_names``: the robot's name for each of the checkpoint's proprio joints, in the
    checkpoint's order (7 arm joints, then 2 gripper fingers); empty = the checkpoint's own names.

    Raises:
        ValueError: naming every checkpoint joint left without a robot joint (too few or empty names),
            the surplus names, and duplicates.
    """
    own = wire_contract().joint_names
    names = [str(n).strip() for n in (names or [])]
    if not names:
        return own
    problems = []
    missing = [own[i] for i in range(len(own)) if i >= len(names) or not names[i]]
    if missing:
        problems.append(f"no robot joint given for the checkpoint's {missing}")
    if len(names) > len(own):
        problems.append(f"{len(names) - len(own)} name(s) too many: {names[len(own):]}")
    dup = list(duplicates([n for n in names if n]))
    if dup:
        problems.append(f"{dup} given twice (each checkpoint joint needs its own robot joint)")
    if problems:
        raise ValueError(f"proprio_joint_names: {'; '.join(problems)}. It lists the robot's joint name for "
                         f"each of the checkpoint's {len(own)} proprio joints, in this order: {list(own)} "
                         f"(got {names})")
    return tuple(names)


def joint_state_to_arrays(msg: JointState, topic: str,
                          names: tuple[str, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """sensor_msgs/JointState -> (joint_pos (7,), gripper (2,)) float64, matched by joint name.

    Args:
        names: the robot's names of the checkpoint's 9 proprio joints, in its order (see
            :func:`proprio_joint_names`); default the contract's. Other joints in ``msg`` are ignored.

    Raises:
        ConversionError: a mapped joint missing (all missing ones named) or named twice (the rule of
            :func:`~robossm_ros.data.contract.duplicate_names_problem`, as in bags), position/name length
            mismatch, a non-finite value or one over ``MAX_ABS_VALUE`` in magnitude (the bound of bags).
    """
    names = wire_contract().joint_names if names is None else tuple(names)
    vals = _by_name(msg, topic, names)  # (9,)
    return vals[:JOINT_DIM].copy(), vals[JOINT_DIM:].copy()


def arrays_to_joint_state(joint_pos: np.ndarray, gripper: np.ndarray, stamp_ns: int) -> JointState:
    """(7,) arm joints + (2,) gripper -> sensor_msgs/JointState with the contract's joint names."""
    vals = np.concatenate([np.asarray(joint_pos, np.float64).reshape(-1),
                           np.asarray(gripper, np.float64).reshape(-1)])
    names = wire_contract().joint_names
    if vals.shape != (len(names),):
        raise ValueError(f"joint_pos + gripper must have {len(names)} values, got {vals.shape[0]}")
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(names)
    msg.position = vals.tolist()
    return msg


# ------------------------------------------------------------------------------------------ actions
def action_to_msg(action: np.ndarray, stamp_ns: int) -> JointState:
    """(7,) action -> the action message (JointState, names = action names, stamp = observation's).

    Raises:
        ValueError: if the action is not 7 finite values.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be {ACTION_DIM} finite values, got {a.tolist()}")
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.name = list(wire_contract().action_names)
    msg.position = a.tolist()
    return msg


def msg_to_action(msg: JointState, topic: str) -> np.ndarray:
    """The action message -> (7,) float64, matched by action name.

    Raises:
        ConversionError: an action name missing or named twice, length mismatch, a non-finite value or
            one over ``MAX_ABS_VALUE`` in magnitude.
    """
    return _by_name(msg, topic, wire_contract().action_names)


MAX_ANNOUNCEMENT_CHARS = 4096
"""The sim bridge's episode announcement is ~200 characters of flat JSON; anything far longer is not one."""


def parse_episode_announcement(text: str) -> tuple[dict, tuple]:
    """The sim bridge's latched ``episode`` message: ``(its JSON object, (episode, first_stamp_ns))``.

    Raises:
        ValueError: one line naming what was expected and the start of what came (text too long to be an
            announcement, not JSON, nested too deep, not an object, no ``episode`` field).
    """
    shown = repr(text[:80]) + ("..." if len(text) > 80 else "")
    if len(text) > MAX_ANNOUNCEMENT_CHARS:
        raise ValueError(f"expected JSON with an 'episode' field of at most {MAX_ANNOUNCEMENT_CHARS} characters, "
                         f"got {len(text)} characters: {shown}")
    try:
        info = json.loads(text)
        return info, (info["episode"], info.get("first_stamp_ns"))
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        raise ValueError(f"expected JSON with an 'episode' field, got {shown} ({type(exc).__name__})") from None
