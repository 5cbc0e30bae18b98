"""Demonstration bags: one rosbag2 bag (MCAP, zstd chunks, metadata.yaml v9) per Episode, and back.

ROS-free: uses ``rosbags`` only, so it runs anywhere; the bags are ordinary rosbag2 bags that
``ros2 bag info/play`` and ``mcap``/``mcap-ros2-support`` read. Topics, types and names come from
the wire contract (msg_specs/, see :mod:`robossm_ros.data.contract`).

Pairing of streams into control steps (documented rule, see :func:`read_episode`):
- ``exact`` (bags with a demo_info topic, i.e. written by :func:`write_episode`): one message per
  topic per step, identical header stamps; anything else is an error.
- ``nearest`` (bags recorded elsewhere): the action stream defines the steps; each step takes, from
  every observation stream, the latest message stamped at or before the action's stamp (the action's
  header stamp is the stamp of the observation it answers). Actions earlier than the first message of
  some observation stream are dropped; an observation older than ``max_lag_s`` is an error.

The optional ``object_poses`` topic (tf2_msgs/TFMessage, training-only simulator ground truth) follows
the same rule when present: ``exact``: one message per step with the step's stamp; ``nearest``: the
latest message at or before each step. Bags without it read with ``Episode.object_poses = None``.
"""
from __future__ import annotations

import functools
import glob
import json
import os
import shutil
import tempfile
import warnings
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePath

import numpy as np
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from robossm_ros.data.contract import (IMAGE_ROLES, OBJECT_POSES_TYPE, OPTIONAL_ROLES, REQUIRED_ROLES, ROLES,
                                       TopicMap, load_contract)
from robossm_ros.data.episode import JOINT_DIM, Episode, EpisodeInfo, ObjectPoses

# custom_data keys written into metadata.yaml by write_episode.
FORMAT_KEY = "robossm_ros.format"
FORMAT_VALUE = "demo-bag-1"
CHECKSUM_KEY = "robossm_ros.crc32"  # JSON {topic: crc32 of its serialized messages, in order}
_INFINITE = QosTime(9223372036, 854775807)  # how rosbag2 (Jazzy) writes an infinite QoS duration
# demo_info is latched so a late subscriber of `ros2 bag play` still gets it. The streams record
# no QoS profile: players then use rosbag2's default (reliable, volatile, keep last 10), and
# metadata.yaml stays small (rosbags parses it in pure Python: ~3 ms per profile per read).
_LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                   _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)
_MAX_STAMP_NS = (2**31 - 1) * 10**9  # builtin_interfaces/Time.sec is int32


class BagError(ValueError):
    """A bag that cannot be read as a demonstration; the message names the file and the problem."""


@functools.lru_cache(maxsize=None)
def typestore():
    """The rosbags typestore: ROS 2 Jazzy's standard types (tf2_msgs/TFMessage included) plus the
    contract's DemoInfo."""
    contract = load_contract()
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(contract.demo_info_msgdef, contract.demo_info_type))
    if OBJECT_POSES_TYPE not in store.types:  # built in; register the standard definitions if a store lacks it
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", OBJECT_POSES_TYPE))
    return store


# ----------------------------------------------------------------------------------------- writing

def _stamp(store, ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=int(ns) // 10**9, nanosec=int(ns) % 10**9)


def _header(store, ns: int):
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, ns), frame_id="")


def _image(store, ns: int, frame: np.ndarray):
    h, w, _ = frame.shape  # (H, W, 3) uint8, upright
    return store.types["sensor_msgs/msg/Image"](
        header=_header(store, ns), height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w,
        data=np.ascontiguousarray(frame).reshape(-1))


def _joint_state(store, ns: int, names: tuple[str, ...], values: np.ndarray):
    empty = np.zeros(0, dtype=np.float64)
    return store.types["sensor_msgs/msg/JointState"](
        header=_header(store, ns), name=list(names), position=np.ascontiguousarray(values, np.float64),
        velocity=empty, effort=empty)


def _object_poses_msg(store, ns: int, frame_id: str, names: tuple[str, ...], poses: np.ndarray):
    """One tf2_msgs/TFMessage: a TransformStamped per object, ``poses`` (n, 7) = xyz + quat xyzw."""
    types = store.types
    header = types["std_msgs/msg/Header"](stamp=_stamp(store, ns), frame_id=frame_id)
    vec, quat = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    tf, stamped = types["geometry_msgs/msg/Transform"], types["geometry_msgs/msg/TransformStamped"]
    return types[OBJECT_POSES_TYPE](transforms=[
        stamped(header=header, child_frame_id=name, transform=tf(
            translation=vec(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=quat(x=float(p[3]), y=float(p[4]), z=float(p[5]), w=float(p[6]))))
        for name, p in zip(names, poses)])


def _check_stamps(stamps: np.ndarray, where: str) -> None:
    if stamps[0] < 0 or stamps[-1] > _MAX_STAMP_NS:
        raise ValueError(f"{where}: stamps_ns must lie in [0, {_MAX_STAMP_NS}] (int32 seconds), "
                         f"got {stamps[0]} .. {stamps[-1]}")
    if len(stamps) > 1 and not np.all(np.diff(stamps) > 0):
        i = int(np.argmin(np.diff(stamps) > 0))
        raise ValueError(f"{where}: stamps_ns must be strictly increasing, step {i + 1} "
                         f"({stamps[i + 1]}) is not after step {i} ({stamps[i]})")


def _write_bag(bagdir: Path, ep: Episode, topics: TopicMap) -> None:
    store = typestore()
    contract = load_contract()
    writer = Writer(bagdir, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    # STORAGE mode = zstd-compressed MCAP chunks; metadata.yaml then says compression "" as
    # rosbag2's own MCAP storage presets (e.g. zstd_fast) do.
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    crcs: dict[str, int] = {}
    with writer:
        conns = {}
        roles = ("demo_info", *REQUIRED_ROLES) + (("object_poses",) if ep.object_poses is not None else ())
        for role in roles:
            conns[role] = writer.add_connection(
                topics.resolve(role), contract.topics[role].type, typestore=store,
                offered_qos_profiles=[_LATCHED_QOS] if role == "demo_info" else [])

        def put(role: str, ns: int, msg) -> None:
            data = store.serialize_cdr(msg, conns[role].msgtype)
            crcs[conns[role].topic] = zlib.crc32(data, crcs.get(conns[role].topic, 0))
            writer.write(conns[role], int(ns), data)

        info_type = store.types[contract.demo_info_type]
        stamps = ep.stamps_ns
        put("demo_info", stamps[0], info_type(
            header=_header(store, stamps[0]), suite=ep.info.suite, task=ep.info.task,
            language=ep.info.language, init_state_index=int(ep.info.init_state_index),
            success=bool(ep.info.success)))
        proprio = ep.proprio  # (T, 9)
        for t in range(len(ep)):
            ns = int(stamps[t])
            put("agentview_image", ns, _image(store, ns, ep.agentview[t]))
            put("wrist_image", ns, _image(store, ns, ep.wrist[t]))
            put("joint_states", ns, _joint_state(store, ns, topics.joint_names, proprio[t]))
            put("action", ns, _joint_state(store, ns, topics.action_names, ep.actions[t]))
            if ep.object_poses is not None:
                put("object_poses", ns, _object_poses_msg(store, ns, contract.object_poses_frame,
                                                          ep.object_poses.names, ep.object_poses.poses[t]))
        writer.set_custom_data(FORMAT_KEY, FORMAT_VALUE)
        writer.set_custom_data(CHECKSUM_KEY, json.dumps({k: f"{v:08x}" for k, v in crcs.items()}))


def _fsync_tree(path: Path) -> None:
    for p in [*path.iterdir(), path]:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def is_bag_dir(path: Path) -> bool:
    """True if ``path`` is a rosbag2 bag directory (has metadata.yaml)."""
    return path.is_dir() and (path / "metadata.yaml").is_file()


def write_episode(path: str | Path, episode: Episode, topics: TopicMap | None = None, *,
                  overwrite: bool = False) -> Path:
    """Write one episode as one rosbag2 bag directory, atomically.

    The bag is written into a hidden temporary sibling directory, flushed to disk, then renamed,
    so ``path`` exists only once the bag is complete; on any failure nothing is left behind.

    Args:
        path: the bag directory to create, e.g. ``data/libero_object/<task>/demo_007``.
        episode: the demonstration; must pass ``Episode.validate`` and have strictly increasing
            ``stamps_ns``.
        topics: topic names to write under; default: the contract's, in the root namespace.
        overwrite: replace an existing bag at ``path`` (never a directory that is not a bag).

    Returns:
        ``path`` as a Path.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False, or it exists and is not a bag.
        ValueError: the episode is malformed (names the field).
    """
    final = Path(path)
    episode.validate(source=str(final))
    _check_stamps(episode.stamps_ns, str(final))
    topics = topics or TopicMap()
    if final.exists() or final.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{final}: a bag already exists there (pass overwrite=True to replace it)")
        if not is_bag_dir(final):
            raise FileExistsError(f"{final}: exists and is not a rosbag2 bag directory; refusing to replace it")
    final.parent.mkdir(parents=True, exist_ok=True)
    # The hidden temporary lives beside the target (same file system, so the rename is atomic);
    # the bag inside it already has its final name, which rosbags uses for the .mcap file.
    tmp_root = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    try:
        staged = tmp_root / final.name
        _write_bag(staged, episode, topics)
        _fsync_tree(staged)
        if final.exists():
            os.rename(final, tmp_root / "replaced")
        os.rename(staged, final)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return final


# ----------------------------------------------------------------------------------------- reading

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


def _bag_location(path: Path) -> Path:
    """The path rosbags should open: a bag directory, or a bare .mcap file."""
    if not path.exists():
        raise BagError(f"{path}: does not exist")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return path
        if any(path.glob("*.mcap")) or any(path.glob("*.db3")):
            raise BagError(f"{path}: has storage files but no metadata.yaml (incomplete recording? "
                           f"rosbag2 writes metadata.yaml last)")
        raise BagError(f"{path}: not a rosbag2 bag (expected a directory with metadata.yaml)")
    if path.suffix == ".mcap":
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
        return path
    if path.name == "metadata.yaml":
        return path.parent
    raise BagError(f"{path}: not a rosbag2 bag (expected a bag directory or an .mcap file)")


def _load_metadata(bag: Path) -> dict:
    """metadata.yaml's rosbag2_bagfile_information, parsed with libyaml (rosbags' own pure-Python
    parse costs ~50 ms per bag, more than decoding a 200-step 64 px episode)."""
    path = bag / "metadata.yaml"
    try:
        doc = yaml.load(path.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
        return info
    except Exception as exc:
        raise BagError(f"{path}: not a valid rosbag2 metadata.yaml: {type(exc).__name__}: {exc}") from exc


def _open_reader(loc: Path) -> tuple[Reader, dict | None]:
    """An opened rosbags Reader for ``loc`` and its parsed metadata.yaml (None for a bare .mcap).

    Fast path: a single uncompressed-file MCAP bag is opened through its .mcap file; everything
    else (split bags, sqlite3, file compression) goes through rosbags' directory reader.
    """
    meta = _load_metadata(loc) if loc.is_dir() else None
    target = loc
    if meta is not None:
        files = meta.get("relative_file_paths") or []
        if (meta.get("storage_identifier") == "mcap" and len(files) == 1
                and (meta.get("compression_mode") or "none").lower() == "none"
                and isinstance(meta.get("version"), int) and meta["version"] <= Writer.VERSION_LATEST):
            target = loc / PurePath(str(files[0])).name
            if not target.is_file():
                raise BagError(f"{loc}: metadata.yaml lists storage file {files[0]!r}, which is missing")
    try:
        reader = Reader(target)
        reader.open()
    except Exception as exc:  # rosbags raises many types for damaged files
        raise BagError(f"{loc}: cannot open bag (truncated or corrupt?): {type(exc).__name__}: {exc}") from exc
    return reader, meta


def _meta_counts(meta: dict | None, src: Path) -> dict[str, int]:
    """topic -> message count recorded in metadata.yaml ({} for a bare .mcap)."""
    if meta is None:
        return {}
    try:
        out: dict[str, int] = {}
        for t in meta.get("topics_with_message_count") or []:
            name = t["topic_metadata"]["name"]
            out[name] = out.get(name, 0) + int(t["message_count"])
        return out
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{src}/metadata.yaml: malformed topics_with_message_count: {exc}") from exc


def _select_connections(reader: Reader, src: Path, topics: TopicMap,
                        roles: Iterable[str] = ROLES, optional: Iterable[str] = OPTIONAL_ROLES,
                        hint: str = "Bags recorded with other topic names need a TopicMap.") -> dict[str, list]:
    """role -> the bag's connections of that role's topic, for each of ``roles``; a missing topic is
    an error unless the role is ``optional``, a wrong message type always is."""
    contract = load_contract()
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    present = sorted(by_topic)
    chosen = {}
    for role in roles:
        name = topics.resolve(role)
        conns = by_topic.get(name, [])
        if not conns:
            if role in optional:
                continue
            raise BagError(f"{src}: missing topic {name!r} ({role}); the bag has {present}. {hint}")
        want = contract.topics[role].type
        wrong = sorted({c.msgtype for c in conns} - {want})
        if wrong:
            raise BagError(f"{src}: topic {name!r} ({role}) has type {wrong[0]}, expected {want}")
        chosen[role] = conns
    return chosen


def _check_integrity(src: Path, meta: dict | None, counts: dict[str, int], crcs: dict[str, int]) -> None:
    """Compare what was read (messages and CRC32 per topic) with what metadata.yaml recorded."""
    # metadata.yaml's counts were written when the recording closed; fewer messages in the
    # storage file means it was cut short or damaged since.
    recorded = _meta_counts(meta, src)
    for topic, n in counts.items():
        if topic in recorded and n != recorded[topic]:
            raise BagError(f"{src}: topic {topic!r}: metadata.yaml lists {recorded[topic]} messages "
                           f"but the storage file holds {n} (truncated or corrupt bag)")
    sums = ((meta or {}).get("custom_data") or {}).get(CHECKSUM_KEY)
    if sums:
        for topic, crc in json.loads(sums).items():
            if topic in crcs and f"{crcs[topic]:08x}" != crc:
                raise BagError(f"{src}: topic {topic!r}: message data fails its CRC32 checksum "
                               f"(corrupt bag: bytes changed since it was written)")


def _read_streams(reader: Reader, src: Path, chosen: dict[str, list], meta: dict | None) -> dict[str, _Stream]:
    store = typestore()
    conn_role = {id(c): role for role, conns in chosen.items() for c in conns}
    streams = {role: _Stream(conns[0].topic) for role, conns in chosen.items()}
    crcs: dict[str, int] = {}
    all_conns = [c for conns in chosen.values() for c in conns]
    for conn, log_ns, raw in reader.messages(connections=all_conns):
        s = streams[conn_role[id(conn)]]
        crcs[conn.topic] = zlib.crc32(raw, crcs.get(conn.topic, 0))
        s.log_ns.append(log_ns)
        s.msgs.append(store.deserialize_cdr(raw, conn.msgtype))
    _check_integrity(src, meta, {s.topic: len(s.msgs) for s in streams.values()}, crcs)
    return streams


def read_raw_messages(path: str | Path, topics: TopicMap | None = None,
                      roles: Iterable[str] = REQUIRED_ROLES,
                      hint: str = "Bags recorded with other topic names need a TopicMap."
                      ) -> tuple[Path, list[tuple[int, str, bytes]]]:
    """The serialized (CDR) messages of ``roles`` in log-time order, undecoded: what a player
    republishes byte for byte. The same checks as :func:`read_episode` (missing topic, wrong type,
    truncated or corrupt storage, message counts and checksums), without decoding.

    Returns:
        (the bag's location, [(log time ns, role, raw bytes)]).

    Raises:
        BagError: naming the file and what is wrong (``hint`` is appended to a missing-topic error).
    """
    topics = topics or TopicMap()
    roles = list(roles)
    loc = _bag_location(Path(path))
    reader, meta = _open_reader(loc)
    try:
        chosen = _select_connections(reader, loc, topics, roles, optional=(), hint=hint)
        role_of = {id(c): role for role, conns in chosen.items() for c in conns}
        msgs, counts, crcs = [], {}, {}
        try:
            for conn, log_ns, raw in reader.messages(connections=[c for cs in chosen.values() for c in cs]):
                raw = bytes(raw)
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
                crcs[conn.topic] = zlib.crc32(raw, crcs.get(conn.topic, 0))
                msgs.append((log_ns, role_of[id(conn)], raw))
        except Exception as exc:
            raise BagError(f"{loc}: cannot read messages (truncated or corrupt bag): "
                           f"{type(exc).__name__}: {exc}") from exc
        _check_integrity(loc, meta, counts, crcs)
    finally:
        reader.close()
    msgs.sort(key=lambda m: m[0])
    return loc, msgs


def _decode_images(s: _Stream, src: Path, role: str, image_size: tuple[int, int] | None) -> np.ndarray:
    if not s.msgs:
        raise BagError(f"{src}: topic {s.topic!r} ({role}) has no messages")
    first = s.msgs[0]
    h, w = int(first.height), int(first.width)
    if image_size is not None and (h, w) != tuple(image_size):
        raise BagError(f"{src}: topic {s.topic!r}: images are {h}x{w} (HxW), expected "
                       f"{image_size[0]}x{image_size[1]}")
    out = np.empty((len(s.msgs), h, w, 3), dtype=np.uint8)  # (N, H, W, 3)
    for i, m in enumerate(s.msgs):
        if m.encoding != "rgb8":
            raise BagError(f"{src}: topic {s.topic!r} message {i}: image encoding {m.encoding!r}, "
                           f"expected 'rgb8'")
        if (m.height, m.width) != (h, w):
            raise BagError(f"{src}: topic {s.topic!r} message {i}: image is {m.height}x{m.width}, "
                           f"message 0 is {h}x{w}")
        if m.step < 3 * w or len(m.data) != m.step * h:
            raise BagError(f"{src}: topic {s.topic!r} message {i}: step {m.step} and {len(m.data)} "
                           f"data bytes do not fit {h}x{w} rgb8 (expected step >= {3 * w}, "
                           f"data = step * height)")
        # step may exceed 3 * W (row padding is legal in sensor_msgs/Image): drop the padding.
        out[i] = np.asarray(m.data, dtype=np.uint8).reshape(h, m.step)[:, : 3 * w].reshape(h, w, 3)
    return out


def _decode_joint_states(s: _Stream, src: Path, role: str, names: tuple[str, ...]) -> np.ndarray:
    out = np.empty((len(s.msgs), len(names)), dtype=np.float64)  # (N, len(names))
    order = None
    last_names = None
    for i, m in enumerate(s.msgs):
        if list(m.name) != last_names:
            last_names = list(m.name)
            if not last_names and len(m.position) == len(names):
                order = np.arange(len(names))  # unnamed but the right length: contract order
            else:
                missing = [n for n in names if n not in last_names]
                if missing:
                    raise BagError(f"{src}: topic {s.topic!r} ({role}) message {i}: names {last_names} "
                                   f"lack {missing}; expected {list(names)}")
                order = np.array([last_names.index(n) for n in names])
        if len(m.position) != len(last_names or names):
            raise BagError(f"{src}: topic {s.topic!r} ({role}) message {i}: {len(m.position)} positions "
                           f"for {len(last_names or names)} names")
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
    if len(set(names)) != len(names) or not all(names):
        raise BagError(f"{where} message 0: child_frame_ids must be distinct non-empty object names, "
                       f"got {list(names)}")
    col = {n: j for j, n in enumerate(names)}
    poses = np.empty((len(s.msgs), len(names), 7), dtype=np.float64)  # (N, n_objects, 7)
    msg_stamps = np.empty(len(s.msgs), dtype=np.int64)
    for i, m in enumerate(s.msgs):
        got = [tr.child_frame_id for tr in m.transforms]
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
    return _info_from_msg(s.msgs[0])  # latched, written once; the first one is the recording's own


def _info_from_msg(m) -> EpisodeInfo:
    return EpisodeInfo(suite=m.suite, task=m.task, language=m.language,
                       init_state_index=int(m.init_state_index), success=bool(m.success))


def read_episode(path: str | Path, topics: TopicMap | None = None, info: EpisodeInfo | None = None,
                 image_size: int | tuple[int, int] | None = None, *, pairing: str = "auto",
                 max_lag_s: float = 0.5) -> Episode:
    """Read one demonstration bag into an Episode (bit-exact inverse of :func:`write_episode`).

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
    loc = _bag_location(src)
    reader, meta = _open_reader(loc)
    try:
        chosen = _select_connections(reader, loc, topics)
        try:
            streams = _read_streams(reader, loc, chosen, meta)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{loc}: cannot read messages (truncated or corrupt bag): "
                           f"{type(exc).__name__}: {exc}") from exc
    finally:
        reader.close()
    if pairing == "auto":
        pairing = "exact" if "demo_info" in streams else "nearest"
    stamps, idx = _pair_indices(streams, loc, pairing, int(max_lag_s * 1e9))
    images = {r: _decode_images(streams[r], loc, r, image_size)[idx[r]] for r in IMAGE_ROLES}
    proprio = _decode_joint_states(streams["joint_states"], loc, "joint_states", topics.joint_names)
    actions = _decode_joint_states(streams["action"], loc, "action", topics.action_names)
    proprio = proprio[idx["joint_states"]]
    ep = Episode(agentview=images["agentview_image"], wrist=images["wrist_image"],
                 joint_pos=np.ascontiguousarray(proprio[:, :JOINT_DIM]),
                 gripper=np.ascontiguousarray(proprio[:, JOINT_DIM:]),
                 actions=actions[idx["action"]], stamps_ns=stamps.astype(np.int64),
                 info=info if info is not None else (_decode_info(streams) or EpisodeInfo()),
                 object_poses=_decode_object_poses(streams, loc, stamps.astype(np.int64), pairing))
    try:
        return ep.validate(source=str(loc))
    except ValueError as exc:
        raise BagError(str(exc)) from exc


# ------------------------------------------------------------------------------------ many bags

_GLOB_CHARS = set("*?[")


def find_bags(sources: str | Path | Iterable[str | Path]) -> list[Path]:
    """Expand bag paths, directories of bags and glob patterns into a sorted list of bags.

    A directory is a bag if it has metadata.yaml or storage files (a storage file without
    metadata.yaml is reported when read); any other directory is searched recursively. Hidden
    entries (names starting with '.', e.g. an in-progress write_episode) are skipped.

    Raises:
        BagError: a source does not exist, matches nothing, or holds no bag.
    """
    if isinstance(sources, (str, Path)):
        sources = [sources]
    found: list[Path] = []
    for source in sources:
        text = str(source)
        if _GLOB_CHARS & set(text):
            matches = sorted(Path(m) for m in glob.glob(text))
            if not matches:
                raise BagError(f"{text}: no file or directory matches this pattern")
        else:
            matches = [Path(text)]
        for m in matches:
            bags = list(_walk(m))
            if not bags:
                raise BagError(f"{m}: no rosbag2 bags found (expected bag directories with metadata.yaml)")
            found += bags
    return sorted(dict.fromkeys(found))


def _walk(path: Path, seen: set[tuple[int, int]] | None = None) -> Iterator[Path]:
    """The bags under ``path``. Symbolic links are followed, but every directory is entered once
    (``seen`` holds (device, inode) of the directories visited): a link back up the tree (a symlink
    loop) used to recurse for ever, hanging `bags inspect`, node start-up and prompt changes."""
    if not path.exists():
        raise BagError(f"{path}: does not exist")
    if not path.is_dir():
        yield path  # a file: read_episode says whether it is a bag
        return
    seen = set() if seen is None else seen
    try:
        st = path.stat()
    except OSError as exc:  # e.g. permission denied on a link target
        raise BagError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    key = (st.st_dev, st.st_ino)
    if key in seen:  # a loop, or a second link to a directory already searched
        return
    seen.add(key)
    if (path / "metadata.yaml").is_file() or any(path.glob("*.mcap")) or any(path.glob("*.db3")):
        yield path
        return
    for child in sorted(path.iterdir()):
        if child.is_dir() and not child.name.startswith("."):
            yield from _walk(child, seen)


def iter_episodes(sources: str | Path | Iterable[str | Path], skip_bad: bool = False,
                  skipped: list[tuple[Path, str]] | None = None, **kwargs) -> Iterator[tuple[Path, Episode]]:
    """Yield ``(bag_path, Episode)`` for every bag in ``sources`` (see :func:`find_bags`).

    Args:
        sources: bag paths, directories of bags, glob patterns.
        skip_bad: on a BagError, warn, record ``(path, reason)`` in ``skipped`` and go on.
        skipped: a list that receives the skipped bags.
        **kwargs: passed to :func:`read_episode` (topics, info, image_size, pairing, max_lag_s).

    Raises:
        BagError: the first bad bag when ``skip_bad`` is False.
    """
    for bag in find_bags(sources):
        try:
            ep = read_episode(bag, **kwargs)
        except BagError as exc:
            if not skip_bad:
                raise
            warnings.warn(f"skipping bad bag {bag}: {exc}", stacklevel=2)
            if skipped is not None:
                skipped.append((bag, str(exc)))
            continue
        yield bag, ep


class EpisodeList(list):
    """A list of Episodes that also says where each came from and which bags were skipped."""

    def __init__(self, episodes=(), paths=(), skipped=()):
        super().__init__(episodes)
        self.paths: list[Path] = list(paths)  # paths[i] is the bag of self[i]
        self.skipped: list[tuple[Path, str]] = list(skipped)  # (bag, reason)


def read_episodes(sources: str | Path | Iterable[str | Path], skip_bad: bool = False,
                  **kwargs) -> EpisodeList:
    """Read every bag in ``sources`` (paths, directories of bags, globs), in sorted path order.

    Returns:
        An :class:`EpisodeList` (a list of Episode) with ``.paths`` and ``.skipped``.

    Raises:
        BagError: the first bad bag (``skip_bad=False``), or no bag could be read at all.
    """
    skipped: list[tuple[Path, str]] = []
    pairs = list(iter_episodes(sources, skip_bad=skip_bad, skipped=skipped, **kwargs))
    if not pairs:
        raise BagError("no bag could be read: " + "; ".join(r for _, r in skipped))
    return EpisodeList([e for _, e in pairs], [p for p, _ in pairs], skipped)


# -------------------------------------------------------------------------------------- summary

@dataclass
class BagSummary:
    """What ``robossm bags inspect`` prints; read from the index, without decoding images."""

    path: Path
    storage: str  # "mcap" / "sqlite3"
    size_bytes: int  # on disk, all files of the bag
    message_count: int
    start_ns: int
    duration_ns: int  # last message minus first message
    topics: list[tuple[str, str, int]]  # (topic, type, message count)
    compression: str  # "zstd chunks", "zstd file", ...
    info: EpisodeInfo | None  # from demo_info, if the bag has it
    custom_data: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


def summarize_bag(path: str | Path, topics: TopicMap | None = None) -> BagSummary:
    """Topics, counts, duration and demo info of one bag, from its index (fast).

    Raises:
        BagError: not a bag, or it cannot be opened.
    """
    loc = _bag_location(Path(path))
    topics = topics or TopicMap()
    reader, meta = _open_reader(loc)
    try:
        counts: dict[tuple[str, str], int] = {}
        for c in reader.connections:
            counts[(c.topic, c.msgtype)] = counts.get((c.topic, c.msgtype), 0) + c.msgcount
        info = None
        info_conns = [c for c in reader.connections if c.topic == topics.resolve("demo_info")
                      and c.msgtype == load_contract().demo_info_type]
        if info_conns:
            try:
                for _, _, raw in reader.messages(connections=info_conns):
                    info = _info_from_msg(typestore().deserialize_cdr(raw, info_conns[0].msgtype))
                    break
            except Exception as exc:
                raise BagError(f"{loc}: cannot read the demo_info message: {type(exc).__name__}: {exc}") from exc
        files = [p for p in (loc.iterdir() if loc.is_dir() else [loc]) if p.is_file()]
        storage = "mcap" if any(p.suffix == ".mcap" for p in files) else "sqlite3"
        # rosbags keeps each MCAP file's chunk index; "storage" compression shows only there.
        storages = getattr(reader.storage, "storages", [reader.storage])
        chunks = ",".join(sorted({c.compression for st in storages for c in getattr(st, "chunks", [])} - {""}))
        mode = reader.compression_mode
        compression = f"{reader.compression_format} {mode}" if mode else (f"{chunks} chunks" if chunks else "none")
        n = reader.message_count
        return BagSummary(
            path=loc, storage=storage, size_bytes=sum(p.stat().st_size for p in files), message_count=n,
            start_ns=reader.start_time if n else 0, duration_ns=max(0, reader.duration - 1) if n else 0,
            topics=[(t, ty, c) for (t, ty), c in sorted(counts.items())], compression=compression,
            info=info, custom_data=dict((meta or {}).get("custom_data") or {}))
    finally:
        reader.close()

