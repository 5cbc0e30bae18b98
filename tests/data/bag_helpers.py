"""Helpers for the bag tests: random episodes, bit-exact comparison, bags as another recorder
would write them, and the check that a read fails with one BagError naming the bag."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.contract import TopicMap, load_contract
from robossm_ros.data.episode import Episode, EpisodeInfo

T0 = 1_700_000_000 * 10**9  # a realistic epoch stamp (ns)
PERIOD = 50_000_000  # 20 Hz


def random_episode(steps: int = 30, size: int = 64, seed: int = 0) -> Episode:
    """Uniform-noise images and full-precision floats: the hardest case for a bit-exact round trip."""
    rng = np.random.default_rng(seed)
    return Episode(
        agentview=rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8),
        wrist=rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8),
        joint_pos=rng.normal(size=(steps, 7)), gripper=rng.normal(size=(steps, 2)) * 1e-3,
        actions=rng.uniform(-1, 1, (steps, 7)),
        stamps_ns=T0 + np.arange(steps, dtype=np.int64) * PERIOD + 123,  # odd ns survive too
        info=EpisodeInfo(suite="libero_object", task="pick_up_the_ketchup_and_place_it_in_the_basket",
                         language="pick up the ketchup and place it in the basket",
                         init_state_index=17, success=True))


def assert_same(a: Episode, b: Episode) -> None:
    for name in ("agentview", "wrist", "joint_pos", "gripper", "actions", "stamps_ns"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs"  # bit-exact, NaN-safe


def tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def make_msg(kind: str, ns: int, **kw):
    """One standard message, built with the rosbags typestore."""
    ts = typestore()
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="f")
    if kind == "image":
        img = kw["img"]
        h, w, _ = img.shape
        pad = kw.get("pad", 0)
        rows = np.concatenate([img.reshape(h, 3 * w), np.zeros((h, pad), np.uint8)], axis=1)
        return ts.types["sensor_msgs/msg/Image"](
            header=header, height=h, width=w, encoding=kw.get("encoding", "rgb8"), is_bigendian=0,
            step=3 * w + pad, data=rows.reshape(-1))
    empty = np.zeros(0)
    return ts.types["sensor_msgs/msg/JointState"](
        header=header, name=list(kw["names"]), position=np.asarray(kw["values"], np.float64),
        velocity=empty, effort=empty)


def write_raw_bag(path: Path, streams: dict[str, tuple[str, list]],
                  storage: StoragePlugin = StoragePlugin.MCAP) -> Path:
    """A bag as another recorder would write it: no demo_info unless given, no checksums.

    streams: topic -> (type, [(log_ns, message), ...]).
    """
    ts = typestore()
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {t: w.add_connection(t, ty, typestore=ts) for t, (ty, _) in streams.items()}
        msgs = sorted(((ns, t, m) for t, (_, ms) in streams.items() for ns, m in ms), key=lambda x: x[0])
        for ns, t, m in msgs:
            w.write(conns[t], ns, ts.serialize_cdr(m, streams[t][0]))
    return path


def demo_streams(ep: Episode, topics: TopicMap | None = None, drop: str | None = None,
                 encoding: str = "rgb8", with_info: bool = False, short: str | None = None) -> dict:
    """The contract's streams of ``ep`` (optionally one dropped / one short / another encoding)."""
    tm = topics or TopicMap()
    c = load_contract()
    out = {
        tm.resolve("agentview_image"): ("sensor_msgs/msg/Image",
                                        [(s, make_msg("image", s, img=f, encoding=encoding)) for s, f in
                                         zip(ep.stamps_ns.tolist(), ep.agentview)]),
        tm.resolve("wrist_image"): ("sensor_msgs/msg/Image",
                                    [(s, make_msg("image", s, img=f, encoding=encoding)) for s, f in
                                     zip(ep.stamps_ns.tolist(), ep.wrist)]),
        tm.resolve("joint_states"): ("sensor_msgs/msg/JointState",
                                     [(s, make_msg("js", s, names=c.joint_names, values=p)) for s, p in
                                      zip(ep.stamps_ns.tolist(), ep.proprio)]),
        tm.resolve("action"): ("sensor_msgs/msg/JointState",
                               [(s, make_msg("js", s, names=c.action_names, values=a)) for s, a in
                                zip(ep.stamps_ns.tolist(), ep.actions)]),
    }
    if with_info:
        ts = typestore()
        m = ts.types[c.demo_info_type](header=make_msg("js", int(ep.stamps_ns[0]), names=[], values=[]).header,
                                       suite="s", task="t", language="l", init_state_index=0, success=True)
        out[tm.resolve("demo_info")] = (c.demo_info_type, [(int(ep.stamps_ns[0]), m)])
    if drop:
        del out[tm.resolve(drop)]
    if short:
        ty, ms = out[tm.resolve(short)]
        out[tm.resolve(short)] = (ty, ms[:-1])
    return out


def expect_bag_error(path: Path, match: str, **kwargs) -> BagError:
    with pytest.raises(BagError) as err:
        read_episode(path, **kwargs)
    msg = str(err.value)
    assert str(path) in msg, msg
    assert match in msg, msg
    return err.value

