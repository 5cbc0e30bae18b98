"""Reading: one demonstration bag into an Episode, bit-exact inverse of
:func:`~robossm_ros.data.bag_write.write_episode`: its streams paired into control steps and decoded.

Pairing of streams into control steps (documented rule, see :func:`read_episode`):
- ``exact`` (bags with a demo_info topic, i.e. written by ``write_episode``): one message per
  topic per step, identical header stamps; anything else is an error.
- ``nearest`` (bags recorded elsewhere): the action stream defines the steps; each step takes, from
  every observation stream, the latest message stamped at or before the action's stamp (the action's
  header stamp is the stamp of the observation it answers). Actions earlier than the first message of
  some observation stream are dropped; an observation older than ``max_lag_s`` is an error.

The optional ``object_poses`` topic (tf2_msgs/TFMessage, training-only simulator ground truth) follows
the same rule when present: ``exact``: one message per step with the step's stamp; ``nearest``: the
latest message at or before each step. Bags without it read with ``Episode.object_poses = None``.

Names: a JointState naming a joint it is read for twice, or an object_poses message naming an object twice,
is an error naming the joint or object (the live node drops such a message: one rule,
:func:`~robossm_ros.data.contract.duplicate_names_problem`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_messages import bag_location, open_reader, read_messages, select_connections
from robossm_ros.data.bag_metadata import load_metadata
from robossm_ros.data.bag_write import GENERATION_KEY, RENDER_DETAIL_KEY
from robossm_ros.data.contract import IMAGE_ROLES, REQUIRED_ROLES, TopicMap, duplicate_names_problem, load_contract
from robossm_ros.data.episode import JOINT_DIM, Episode, EpisodeInfo, ObjectPoses
from robossm_ros.data.parsing import load_json


@dataclass
class _Stream:
    """The messages of one role, in bag order: log times, header stamps, decoded messages."""

    topic: str
    log_ns: list[int] = field(default_factory=list)
    msgs: list = field(default_factory=list)

    @property
    def stamps(self) -> np.ndarray:
        """(N,) int64 header stamps; a zero stamp (unstamped publisher) falls back to log time."""
        out = np.empty(len(self.msgs), dtype=np.int64)
        for i, (m, log) in enumerate(zip(self.msgs, self.log_ns)):
            ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            out[i] = ns if ns else log
        return out


def _decode_images(s: _Stream, src: Path, role: str, image_size: tuple[int, int] | None) -> np.ndarray:
    """(N, H, W, 3) uint8 from the stream's Image messages. Every header (encoding, size, step, data
    length) is checked against the contract before the array is allocated: a header claiming 65535x65535
    over a few bytes of data would otherwise ask for a 1.43 TiB array. Checked, the array holds no more bytes than
    the messages already read."""
    if not s.msgs:
        raise BagError(f"{src}: topic {s.topic!r} ({role}) has no messages")
    first = s.msgs[0]
    h, w = int(first.height), int(first.width)
    if image_size is not None and (h, w) != tuple(image_size):
        raise BagError(f"{src}: topic {s.topic!r}: images are {h}x{w} (HxW), expected "
                       f"{image_size[0]}x{image_size[1]}")
    for i, m in enumerate(s.msgs):
        if m.encoding != "rgb8":
            raise BagError(f"{src}: topic {s.topic!r} message {i}: image encoding {m.encoding!r}, "
                           f"expected 'rgb8'")
        if (m.height, m.width) != (h, w):
            raise BagError(f"{src}: topic {s.topic!r} message {i}: image is {m.height}x{m.width}, "
                           f"message 0 is {h}x{w}")
        if h < 1 or w < 1 or m.step < 3 * w or len(m.data) != m.step * h:
            raise BagError(f"{src}: topic {s.topic!r} message {i}: step {m.step} and {len(m.data)} "
                           f"data bytes do not fit {h}x{w} rgb8 (expected height, width >= 1, step >= "
                           f"{3 * w}, data = step * height)")
    out = np.empty((len(s.msgs), h, w, 3), dtype=np.uint8)  # (N, H, W, 3)
    for i, m in enumerate(s.msgs):
        # step may exceed 3 * W (row padding is legal in sensor_msgs/Image): drop the padding.
        out[i] = np.asarray(m.data, dtype=np.uint8).reshape(h, m.step)[:, : 3 * w].reshape(h, w, 3)
    return out


def _message_at(i: int, steps: np.ndarray) -> str:
    """"message I (step K)": a message of a stream and the first control step that reads it (none: a
    message that nearest pairing passed over)."""
    k = np.flatnonzero(steps == i)
    return f"message {i}" + (f" (step {k[0]})" if len(k) else "")


def _decode_joint_states(s: _Stream, src: Path, role: str, names: tuple[str, ...],
                         steps: np.ndarray) -> np.ndarray:
    """(N, len(names)) float64: each message's positions of ``names``, matched by name (an unnamed message
    of the right length is in contract order); ``steps`` (T,) are the message each control step reads.
    A message naming one of ``names`` twice is refused (:func:`~robossm_ros.data.contract.duplicate_names_problem`)."""
    out = np.empty((len(s.msgs), len(names)), dtype=np.float64)  # (N, len(names))
    order = None
    last_names = None
    for i, m in enumerate(s.msgs):
        if list(m.name) != last_names:
            last_names = list(m.name)
            if not last_names and len(m.position) == len(names):
                order = np.arange(len(names))  # unnamed but the right length: contract order
            else:
                where = f"{src}: topic {s.topic!r} ({role}) {_message_at(i, steps)}"
                missing = [n for n in names if n not in last_names]
                if missing:
                    raise BagError(f"{where}: names {last_names} lack {missing}; expected {list(names)}")
                repeated = duplicate_names_problem(last_names, names)
                if repeated:
                    raise BagError(f"{where}: {repeated}")
                order = np.array([last_names.index(n) for n in names])
        if len(m.position) != len(last_names or names):
            raise BagError(f"{src}: topic {s.topic!r} ({role}) {_message_at(i, steps)}: {len(m.position)} "
                           f"positions for {len(last_names or names)} names")
        out[i] = np.asarray(m.position, dtype=np.float64)[order]
    return out


def _pair_indices(streams: dict[str, _Stream], src: Path, pairing: str,
                  max_lag_ns: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Steps of the episode: (T,) stamps and, per role, (T,) message indices."""
    act = streams["action"].stamps
    if len(act) > 1 and not np.all(np.diff(act) > 0):
        i = int(np.argmin(np.diff(act) > 0)) + 1
        raise BagError(f"{src}: topic {streams['action'].topic!r}: action stamps must be strictly "
                       f"increasing, message {i} is not")
    obs_roles = [r for r in REQUIRED_ROLES if r != "action"]
    if pairing == "exact":
        counts = {r: len(streams[r].msgs) for r in REQUIRED_ROLES}
        if len(set(counts.values())) != 1:
            raise BagError(f"{src}: unequal stream lengths {counts}; a demo bag has one message per "
                           f"topic per control step")
        for r in obs_roles:
            st = streams[r].stamps
            bad = np.nonzero(st != act)[0]
            if len(bad):
                raise BagError(f"{src}: topic {streams[r].topic!r} step {bad[0]}: stamp {st[bad[0]]} "
                               f"differs from the action stamp {act[bad[0]]}")
        idx = np.arange(len(act))
        return act, {r: idx for r in REQUIRED_ROLES}
    keep = np.ones(len(act), dtype=bool)
    picks = {}
    for r in obs_roles:
        st = streams[r].stamps
        order = np.argsort(st, kind="stable")
        j = np.searchsorted(st[order], act, side="right") - 1  # latest at or before each action
        keep &= j >= 0
        picks[r] = (order, j, st[order])
    if not keep.any():
        raise BagError(f"{src}: no action has an earlier message on every observation topic")
    steps = {"action": np.nonzero(keep)[0]}
    for r, (order, j, sorted_st) in picks.items():
        j = j[keep]
        lag = act[keep] - sorted_st[j]
        if lag.max() > max_lag_ns:
            k = int(np.argmax(lag))
            raise BagError(f"{src}: topic {streams[r].topic!r}: step {k} pairs with an observation "
                           f"{lag[k] / 1e9:.3f} s older than its action (max_lag_s {max_lag_ns / 1e9})")
        steps[r] = order[j]
    return act[keep], steps


def _decode_object_poses(streams: dict[str, _Stream], src: Path, stamps: np.ndarray,
                         pairing: str) -> ObjectPoses | None:
    """The optional object_poses stream as ObjectPoses over the episode's steps (None if absent)."""
    s = streams.get("object_poses")
    if s is None:
        return None
    where = f"{src}: topic {s.topic!r} (object_poses)"
    if not s.msgs:
        raise BagError(f"{where}: has no messages")
    frame = load_contract().object_poses_frame
    names = tuple(tr.child_frame_id for tr in s.msgs[0].transforms)
    if not all(names):
        raise BagError(f"{where} message 0: child_frame_ids must be distinct non-empty object names, "
                       f"got {list(names)}")
    col = {n: j for j, n in enumerate(names)}
    poses = np.empty((len(s.msgs), len(names), 7), dtype=np.float64)  # (N, n_objects, 7)
    msg_stamps = np.empty(len(s.msgs), dtype=np.int64)
    for i, m in enumerate(s.msgs):
        got = [tr.child_frame_id for tr in m.transforms]
        repeated = duplicate_names_problem(got, field_name="transforms[].child_frame_id")
        if repeated:  # every object is read: no copy may be chosen, in message 0 or any later one
            raise BagError(f"{where} message {i}: {repeated}")
        if len(got) != len(names) or set(got) != set(names):
            raise BagError(f"{where} message {i}: objects {got} differ from message 0's {list(names)}")
        stamp = None
        for tr in m.transforms:
            if tr.header.frame_id != frame:
                raise BagError(f"{where} message {i}: {tr.child_frame_id!r} is in frame "
                               f"{tr.header.frame_id!r}, expected {frame!r}")
            ns = tr.header.stamp.sec * 10**9 + tr.header.stamp.nanosec
            if stamp is not None and ns != stamp:
                raise BagError(f"{where} message {i}: transforms carry different stamps")
            stamp = ns
            t, q = tr.transform.translation, tr.transform.rotation
            poses[i, col[tr.child_frame_id]] = (t.x, t.y, t.z, q.x, q.y, q.z, q.w)
        msg_stamps[i] = stamp if stamp else s.log_ns[i]
    if pairing == "exact":
        if len(s.msgs) != len(stamps):
            raise BagError(f"{where}: {len(s.msgs)} messages for {len(stamps)} steps; a demo bag has "
                           f"one object_poses message per control step")
        bad = np.nonzero(msg_stamps != stamps)[0]
        if len(bad):
            raise BagError(f"{where} step {bad[0]}: stamp {msg_stamps[bad[0]]} differs from the action "
                           f"stamp {stamps[bad[0]]}")
        return ObjectPoses(names, poses)
    order = np.argsort(msg_stamps, kind="stable")
    j = np.searchsorted(msg_stamps[order], stamps, side="right") - 1  # latest at or before each step
    if (j < 0).any():
        k = int(np.argmax(j < 0))
        raise BagError(f"{where}: step {k} (stamp {stamps[k]}) precedes the first object_poses message")
    return ObjectPoses(names, poses[order[j]])


def _decode_info(streams: dict[str, _Stream]) -> EpisodeInfo | None:
    s = streams.get("demo_info")
    if s is None or not s.msgs:
        return None
    return info_from_msg(s.msgs[0])  # latched, written once; the first one is the recording's own


def info_from_msg(m) -> EpisodeInfo:
    """The EpisodeInfo of one decoded DemoInfo message."""
    return EpisodeInfo(suite=m.suite, task=m.task, language=m.language,
                       init_state_index=int(m.init_state_index), success=bool(m.success))


def _custom(meta: dict | None, key: str) -> str:
    """custom_data's value of ``key``, "" if none (load_metadata let only strings through)."""
    return ((meta or {}).get("custom_data") or {}).get(key, "")


def render_detail_of(meta: dict | None) -> str:
    """The renderer a bag's metadata.yaml records (``custom_data``), "" if none."""
    return _custom(meta, RENDER_DETAIL_KEY)


def generation_of(meta: dict | None) -> dict:
    """How a generated demo was made, as its metadata.yaml records it ({} if it does not, or not as a
    JSON object nested at most MAX_DEPTH levels: the record is informative, never needed to read the demo)."""
    try:
        value = load_json(_custom(meta, GENERATION_KEY) or "{}")
    except ValueError:  # not JSON, or nested too deep
        return {}
    return value if isinstance(value, dict) else {}


def bag_render_detail(path: str | Path) -> tuple[str, int | None]:
    """The renderer recorded in a bag's metadata.yaml ("" if none, or for a bare .mcap) and its revision,
    as the bag's generation record names it (None if it does not; see
    robossm_ros.sim.render_detail.RENDER_REVISION).

    Raises:
        BagError: not a bag, or its metadata.yaml is invalid.
    """
    loc = bag_location(Path(path))
    meta = load_metadata(loc) if loc.is_dir() else None
    revision = generation_of(meta).get("render_revision")
    return render_detail_of(meta), revision if isinstance(revision, int) and not isinstance(revision, bool) else None


def info_with_metadata(info: EpisodeInfo, meta: dict | None) -> EpisodeInfo:
    """``info`` with what the bag's metadata.yaml records of it (the renderer, how it was made)."""
    return replace(info, render_detail=render_detail_of(meta), generation=generation_of(meta))


def read_episode(path: str | Path, topics: TopicMap | None = None, info: EpisodeInfo | None = None,
                 image_size: int | tuple[int, int] | None = None, *, pairing: str = "auto",
                 max_lag_s: float = 0.5) -> Episode:
    """Read one demonstration bag into an Episode (bit-exact inverse of
    :func:`~robossm_ros.data.bag_write.write_episode`).

    Args:
        path: a bag directory (or its metadata.yaml / .mcap file, or a bare .mcap file).
        topics: the bag's topic names; default: the contract's.
        info: what the demo is of; overrides the bag's demo_info topic. Needed for bags recorded
            elsewhere, which lack demo_info (without either, ``EpisodeInfo()`` is used).
        image_size: expected image size, ``S`` or ``(H, W)``; a bag of another size is an error
            (no resizing happens here).
        pairing: ``"exact"``, ``"nearest"`` or ``"auto"`` (exact if the bag has demo_info, i.e. it was
            generated, else nearest); see the module docstring for the rule.
        max_lag_s: nearest pairing only: the oldest an observation may be relative to its action.

    Returns:
        The Episode; stamps_ns are the action stamps.

    Raises:
        BagError: naming the file and what is wrong (not a bag, truncated/corrupt, missing topic,
            wrong type/encoding/size, unequal stream lengths, ...). The bag is never modified.
    """
    src = Path(path)
    if pairing not in ("auto", "exact", "nearest"):
        raise ValueError(f"pairing must be 'auto', 'exact' or 'nearest', got {pairing!r}")
    if isinstance(image_size, int):
        image_size = (image_size, image_size)
    topics = topics or TopicMap()
    loc = bag_location(src)
    reader, meta = open_reader(loc)
    try:
        chosen = select_connections(reader, loc, topics)
        streams = {role: _Stream(conns[0].topic) for role, conns in chosen.items()}
        for role, log_ns, msg in read_messages(reader, loc, meta, chosen, decode=True):
            streams[role].log_ns.append(log_ns)
            streams[role].msgs.append(msg)
    finally:
        reader.close()
    if pairing == "auto":
        pairing = "exact" if "demo_info" in streams else "nearest"
    stamps, idx = _pair_indices(streams, loc, pairing, int(max_lag_s * 1e9))
    images = {r: _decode_images(streams[r], loc, r, image_size)[idx[r]] for r in IMAGE_ROLES}
    proprio = _decode_joint_states(streams["joint_states"], loc, "joint_states", topics.joint_names,
                                   idx["joint_states"])
    actions = _decode_joint_states(streams["action"], loc, "action", topics.action_names, idx["action"])
    proprio = proprio[idx["joint_states"]]
    ep = Episode(agentview=images["agentview_image"], wrist=images["wrist_image"],
                 joint_pos=np.ascontiguousarray(proprio[:, :JOINT_DIM]),
                 gripper=np.ascontiguousarray(proprio[:, JOINT_DIM:]),
                 actions=actions[idx["action"]], stamps_ns=stamps.astype(np.int64),
                 info=info if info is not None else info_with_metadata(_decode_info(streams) or EpisodeInfo(), meta),
                 object_poses=_decode_object_poses(streams, loc, stamps.astype(np.int64), pairing))
    try:
        return ep.validate(source=str(loc))
    except ValueError as exc:
        raise BagError(str(exc)) from exc

