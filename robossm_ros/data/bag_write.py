"""Writing: one Episode as one rosbag2 bag directory (MCAP, zstd chunks, metadata.yaml v9), atomically."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from robossm_ros.data.bag_format import is_bag_dir, typestore
from robossm_ros.data.bag_integrity import CHECKSUM_KEY, Tally
from robossm_ros.data.contract import OBJECT_POSES_TYPE, REQUIRED_ROLES, TopicMap, load_contract
from robossm_ros.data.episode import Episode

# custom_data keys written into metadata.yaml by write_episode (the checksums: bag_integrity.CHECKSUM_KEY).
FORMAT_KEY = "robossm_ros.format"
FORMAT_VALUE = "demo-bag-1"
RENDER_DETAIL_KEY = "robossm_ros.render_detail"  # which simulator renderer made the images (EpisodeInfo.render_detail)
GENERATION_KEY = "robossm_ros.generation"  # JSON: how a generated demo was made (EpisodeInfo.generation)
_INFINITE = QosTime(9223372036, 854775807)  # how rosbag2 (Jazzy) writes an infinite QoS duration
# demo_info is latched so a late subscriber of `ros2 bag play` still gets it. The streams record
# no QoS profile: players then use rosbag2's default (reliable, volatile, keep last 10), and
# metadata.yaml stays small (rosbags parses it in pure Python, every profile on every read).
_LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                   _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)
_MAX_STAMP_NS = (2**31 - 1) * 10**9  # builtin_interfaces/Time.sec is int32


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
    tally = Tally()
    with writer:
        conns = {}
        roles = ("demo_info", *REQUIRED_ROLES) + (("object_poses",) if ep.object_poses is not None else ())
        for role in roles:
            conns[role] = writer.add_connection(
                topics.resolve(role), contract.topics[role].type, typestore=store,
                offered_qos_profiles=[_LATCHED_QOS] if role == "demo_info" else [])

        def put(role: str, ns: int, msg) -> None:
            data = store.serialize_cdr(msg, conns[role].msgtype)
            tally.add(conns[role].topic, data)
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
        writer.set_custom_data(CHECKSUM_KEY, tally.checksums())
        if ep.info.render_detail:
            writer.set_custom_data(RENDER_DETAIL_KEY, ep.info.render_detail)
        if ep.info.generation:
            writer.set_custom_data(GENERATION_KEY, json.dumps(ep.info.generation, sort_keys=True))


def _fsync_tree(path: Path) -> None:
    for p in [*path.iterdir(), path]:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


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
