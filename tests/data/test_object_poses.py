"""The optional, training-only object_poses topic: Episode field, contract entry, bag round trip."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from robossm_ros.data import bag_write
from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.contract import OBJECT_POSES_TYPE, ROLES, TopicMap, load_contract
from robossm_ros.data.episode import Episode, EpisodeInfo, ObjectPoses

T0 = 1_700_000_000 * 10**9
PERIOD = 50_000_000
NAMES = ("akita_black_bowl_1", "basket_1", "ketchup_1", "main_table", "plate_1")


def make_episode(steps: int = 12, seed: int = 0, poses: bool = True) -> Episode:
    rng = np.random.default_rng(seed)
    op = None
    if poses:
        q = rng.normal(size=(steps, len(NAMES), 4))
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        op = ObjectPoses(NAMES, np.concatenate([rng.normal(size=(steps, len(NAMES), 3)), q], axis=-1))
    return Episode(
        agentview=rng.integers(0, 256, (steps, 16, 16, 3), dtype=np.uint8),
        wrist=rng.integers(0, 256, (steps, 16, 16, 3), dtype=np.uint8),
        joint_pos=rng.normal(size=(steps, 7)), gripper=rng.normal(size=(steps, 2)) * 1e-3,
        actions=rng.uniform(-1, 1, (steps, 7)),
        stamps_ns=T0 + np.arange(steps, dtype=np.int64) * PERIOD + 7,
        info=EpisodeInfo(suite="s", task="t", language="l", init_state_index=3), object_poses=op)


def test_contract_has_the_training_only_topic():
    c = load_contract()
    assert "object_poses" in ROLES
    spec = c.topics["object_poses"]
    assert (spec.name, spec.type) == ("object_poses", "tf2_msgs/msg/TFMessage") == ("object_poses", OBJECT_POSES_TYPE)
    assert c.object_poses_frame == "world"
    assert OBJECT_POSES_TYPE in typestore().types
    assert TopicMap().resolve("object_poses") == "/object_poses"


def test_round_trip_with_poses_is_exact(tmp_path):
    ep = make_episode()
    bag = write_episode(tmp_path / "demo_000", ep)
    back = read_episode(bag)
    assert back.object_poses is not None
    assert back.object_poses.names == NAMES
    assert back.object_poses.poses.dtype == np.float64
    assert back.object_poses.poses.tobytes() == ep.object_poses.poses.tobytes()  # bit-exact
    for name in ("agentview", "wrist", "joint_pos", "gripper", "actions", "stamps_ns"):
        assert getattr(back, name).tobytes() == getattr(ep, name).tobytes(), name
    # listed by inspect (summary from the index), one message per step
    topics = {t: (ty, n) for t, ty, n in summarize_bag(bag).topics}
    assert topics["/object_poses"] == ("tf2_msgs/msg/TFMessage", len(ep))
    # a standard message: mcap-ros2-support decodes it with the step's stamp, frame and names
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/object_poses"])]
    assert len(msgs) == len(ep)
    tr = msgs[3].transforms
    assert [x.child_frame_id for x in tr] == list(NAMES)
    assert {x.header.frame_id for x in tr} == {"world"}
    assert tr[0].header.stamp.sec * 10**9 + tr[0].header.stamp.nanosec == ep.stamps_ns[3]
    p = ep.object_poses.poses[3, 2]
    r = tr[2].transform
    assert (r.translation.x, r.translation.y, r.translation.z,
            r.rotation.x, r.rotation.y, r.rotation.z, r.rotation.w) == tuple(p)


def test_bag_without_poses_reads_as_none_and_has_no_topic(tmp_path):
    bag = write_episode(tmp_path / "demo_000", make_episode(poses=False))
    assert read_episode(bag).object_poses is None
    assert "/object_poses" not in {t for t, _, _ in summarize_bag(bag).topics}


def _raw_bag(tmp_path: Path, ep: Episode, poses_msgs: list) -> Path:
    from tests.data.bag_helpers import demo_streams, write_raw_bag

    streams = demo_streams(ep, with_info=True)  # demo_info -> exact pairing
    streams["/object_poses"] = (OBJECT_POSES_TYPE, poses_msgs)
    return write_raw_bag(tmp_path / "bad", streams)


def _poses_msg(ns: int, names, poses, frame: str = "world"):
    return bag_write._object_poses_msg(typestore(), ns, frame, tuple(names), poses)


@pytest.mark.parametrize("kind, match", [
    ("short", "11 messages for 12 steps"),
    ("names", "differ from message 0's"),
    ("frame", "expected 'world'"),
    ("stamp", "step 5: stamp"),
])
def test_malformed_poses_stream_is_a_clear_error(tmp_path, kind, match):
    ep = make_episode()
    P = ep.object_poses.poses
    stamps = ep.stamps_ns.tolist()
    msgs = [(s, _poses_msg(s, NAMES, P[t])) for t, s in enumerate(stamps)]
    if kind == "short":
        msgs = msgs[:-1]
    elif kind == "names":
        msgs[4] = (stamps[4], _poses_msg(stamps[4], NAMES[:-1] + ("other",), P[4]))
    elif kind == "frame":
        msgs[2] = (stamps[2], _poses_msg(stamps[2], NAMES, P[2], frame="map"))
    elif kind == "stamp":
        msgs[5] = (stamps[5], _poses_msg(stamps[5] + 1, NAMES, P[5]))
    bag = _raw_bag(tmp_path, ep, msgs)
    with pytest.raises(BagError) as err:
        read_episode(bag)
    msg = str(err.value)
    assert "\n" not in msg
    assert str(bag) in msg and "'/object_poses'" in msg and match in msg, msg


def test_well_formed_raw_poses_stream_reads(tmp_path):
    ep = make_episode()
    stamps = ep.stamps_ns.tolist()
    # transforms in another order per message are reordered to message 0's names
    perm = [4, 0, 3, 1, 2]
    msgs = [(s, _poses_msg(s, NAMES, ep.object_poses.poses[t])) for t, s in enumerate(stamps)]
    msgs[6] = (stamps[6], _poses_msg(stamps[6], [NAMES[i] for i in perm], ep.object_poses.poses[6][perm]))
    back = read_episode(_raw_bag(tmp_path, ep, msgs))
    assert back.object_poses.names == NAMES
    assert np.array_equal(back.object_poses.poses, ep.object_poses.poses)


@pytest.mark.parametrize("edit, match", [
    (lambda op: dataclasses.replace(op, poses=op.poses[:, :, :6]), "shape (T, 5, 7)"),
    (lambda op: dataclasses.replace(op, poses=op.poses[:-1]), "'object_poses' has 11 steps, actions has 12"),
    (lambda op: dataclasses.replace(op, poses=op.poses.astype(np.float32)), "must be float64 with ndim=3"),
    (lambda op: dataclasses.replace(op, poses=op.poses[0]), "must be float64 with ndim=3"),
    (lambda op: dataclasses.replace(op, names=op.names[:-1]), "shape (T, 4, 7)"),
    (lambda op: dataclasses.replace(op, names=("a",) * 5), "distinct non-empty"),
    (lambda op: dataclasses.replace(op, poses=np.where(np.arange(7) == 3, np.nan, op.poses)), "must be finite"),
    (lambda op: {"names": op.names, "poses": op.poses}, "must be an ObjectPoses"),
])
def test_validate_catches_bad_poses(tmp_path, edit, match):
    ep = make_episode()
    bad = dataclasses.replace(ep, object_poses=edit(ep.object_poses))
    with pytest.raises(ValueError) as err:
        bad.validate(source="src/demo_1")
    assert "src/demo_1" in str(err.value) and match in str(err.value), str(err.value)
    with pytest.raises(ValueError, match="object_poses"):
        write_episode(tmp_path / "demo_x", bad)
    assert not (tmp_path / "demo_x").exists()
