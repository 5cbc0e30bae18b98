"""Reading demo bags: bit-exact round trip, foreign bags (other names, nearest pairing, sqlite3),
every decoding and pairing error."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from rosbags.rosbag2.enums import StoragePlugin

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.contract import TopicMap, load_contract
from robossm_ros.data.episode import EpisodeInfo
from tests.data.bag_helpers import (PERIOD, T0, assert_same, demo_streams, expect_bag_error, make_msg,
                                    random_episode, tree_digest, write_raw_bag)


def test_round_trip_is_bit_exact(bag, episode):
    back = read_episode(bag)
    assert_same(episode, back)
    assert back.info == episode.info
    # 128 px works the same way (the project's other image size)
    big = random_episode(steps=3, size=128, seed=1)
    assert_same(big, read_episode(write_episode(bag.parent / "big", big), image_size=128))


def test_other_topic_names_round_trip(tmp_path, episode):
    tm = TopicMap.from_overrides(["wrist_image=hand/image", "namespace=/robot1"])
    b = write_episode(tmp_path / "ns", episode, topics=tm)
    assert "/robot1/camera/agentview/image_raw" in {t for t, _, _ in summarize_bag(b, tm).topics}
    assert_same(episode, read_episode(b, topics=tm))
    with pytest.raises(BagError, match="missing topic '/camera/agentview/image_raw'"):
        read_episode(b)


def test_bare_mcap_file_and_metadata_path_load(tmp_path, bag, episode):
    assert_same(episode, read_episode(bag / "metadata.yaml"))
    bare = tmp_path / "elsewhere" / "x.mcap"
    bare.parent.mkdir()
    shutil.copy(bag / "demo_000.mcap", bare)
    assert_same(episode, read_episode(bare))


def test_foreign_bag_other_names_no_demo_info_nearest_earlier_pairing(tmp_path):
    """A real-robot recording: own topic names, joint_states at 100 Hz with extra joints in another
    order, cameras at 20 Hz a few ms before each action, actions before the first image dropped."""
    rng = np.random.default_rng(5)
    n = 12
    act_ns = T0 + np.arange(n, dtype=np.int64) * PERIOD
    cam_ns = act_ns[2:] - 7_000_000  # cameras start late: the first two actions have no image
    frames = rng.integers(0, 256, (len(cam_ns), 16, 20, 3), dtype=np.uint8)
    wrist = rng.integers(0, 256, (len(cam_ns), 16, 20, 3), dtype=np.uint8)
    js_ns = T0 - 30_000_000 + np.arange(5 * n + 6, dtype=np.int64) * 10_000_000
    names = ["panda_joint%d" % i for i in range(1, 8)] + ["finger_l", "finger_r"]
    pos = rng.normal(size=(len(js_ns), 9))
    actions = rng.uniform(-1, 1, (n, 7))
    order = [8, 0, 1, 2, 3, 4, 5, 6, 7]  # the bag's JointState order (+ an extra joint at the end)
    js_msgs = [(int(s), make_msg("js", int(s), names=[names[k] for k in order] + ["head"],
                             values=list(p[order]) + [9.0])) for s, p in zip(js_ns, pos)]
    streams = {
        "/front_cam/color": ("sensor_msgs/msg/Image",
                             [(int(s), make_msg("image", int(s), img=f, pad=4)) for s, f in zip(cam_ns, frames)]),
        "/hand_cam/color": ("sensor_msgs/msg/Image",
                            [(int(s), make_msg("image", int(s), img=f)) for s, f in zip(cam_ns, wrist)]),
        "/franka/joint_states": ("sensor_msgs/msg/JointState", js_msgs),
        "/teleop/action": ("sensor_msgs/msg/JointState",
                           [(int(s) + 2_000_000, make_msg("js", int(s), names=load_contract().action_names,
                                                       values=a)) for s, a in zip(act_ns, actions)]),
        "/tf": ("sensor_msgs/msg/JointState", [(T0, make_msg("js", T0, names=[], values=[]))]),  # ignored
    }
    b = write_raw_bag(tmp_path / "rosbag2_2026_01_01-12_00_00", streams)
    tm = TopicMap(agentview_image="/front_cam/color", wrist_image="/hand_cam/color",
                  joint_states="/franka/joint_states", action="/teleop/action", joint_names=tuple(names))
    label = EpisodeInfo(suite="real", task="stack_cups", language="stack the cups", init_state_index=-1)
    before = tree_digest(b)
    ep = read_episode(b, topics=tm, info=label)
    assert tree_digest(b) == before
    assert ep.info == label
    assert len(ep) == n - 2 and np.array_equal(ep.stamps_ns, act_ns[2:])  # header stamps, not log times
    assert np.array_equal(ep.actions, actions[2:])
    assert ep.agentview.tobytes() == frames.tobytes() and ep.wrist.tobytes() == wrist.tobytes()
    # joint state: the latest at or before each action stamp, columns in the TopicMap's order
    j = np.searchsorted(js_ns, act_ns[2:], side="right") - 1
    assert np.array_equal(ep.proprio, pos[j])
    # without a label: defaults; asking for exact pairing on it: unequal lengths
    assert read_episode(b, topics=tm).info == EpisodeInfo()
    with pytest.raises(BagError, match="unequal stream lengths"):
        read_episode(b, topics=tm, pairing="exact")
    with pytest.raises(BagError, match="older than its action"):
        read_episode(b, topics=tm, max_lag_s=0.005)


def test_foreign_bag_in_contract_names_reads_like_a_generated_one(tmp_path, episode):
    b = write_raw_bag(tmp_path / "rec", demo_streams(episode))
    back = read_episode(b, info=episode.info)
    assert_same(episode, back)
    # sqlite3 storage (Humble's default) goes through rosbags' directory reader
    b = write_raw_bag(tmp_path / "rec_db3", demo_streams(episode, with_info=True), StoragePlugin.SQLITE3)
    back = read_episode(b)
    assert_same(episode, back)
    assert back.info.task == "t"
    s = summarize_bag(b)
    assert (s.storage, s.compression, s.message_count) == ("sqlite3", "none", 4 * len(episode) + 1)


def test_missing_topic(tmp_path, episode):
    b = write_raw_bag(tmp_path / "nowrist", demo_streams(episode, drop="wrist_image"))
    expect_bag_error(b, "missing topic '/camera/wrist/image_raw' (wrist_image)", info=episode.info)


def test_wrong_type_on_a_topic(tmp_path, episode):
    streams = demo_streams(episode)
    streams["/joint_states"] = streams.pop("/camera/wrist/image_raw")  # images on joint_states
    streams["/camera/wrist/image_raw"] = streams["/camera/agentview/image_raw"]
    b = write_raw_bag(tmp_path / "wrongtype", streams)
    expect_bag_error(b, "'/joint_states' (joint_states) has type sensor_msgs/msg/Image, expected sensor_msgs/msg/JointState")


def test_wrong_encoding_and_wrong_size(tmp_path, episode, bag):
    b = write_raw_bag(tmp_path / "bgr", demo_streams(episode, encoding="bgr8"))
    expect_bag_error(b, "image encoding 'bgr8', expected 'rgb8'")
    expect_bag_error(bag, "images are 64x64 (HxW), expected 128x128", image_size=128)
    expect_bag_error(bag, "expected 64x48", image_size=(64, 48))


def test_unequal_stream_lengths(tmp_path, episode):
    b = write_raw_bag(tmp_path / "short", demo_streams(episode, with_info=True, short="joint_states"))
    err = expect_bag_error(b, "unequal stream lengths")
    assert "'joint_states': 29" in str(err) and "'action': 30" in str(err)


@pytest.mark.parametrize("field,row,col,value,want", [
    ("joint_pos", 3, 2, float("nan"), "must be finite, got nan at step 3 (joint 2)"),
    ("joint_pos", 0, 6, 1e38, "must be at most 1e+06 in magnitude, got 1e+38 at step 0 (joint 6)"),
    ("gripper", 5, 1, -1e300, "must be at most 1e+06 in magnitude, got -1e+300 at step 5 (finger 1)"),
    ("actions", 7, 6, float("inf"), "must be finite, got inf at step 7 (gripper)"),
])
def test_nan_inf_and_huge_values_name_the_bag_field_and_step(tmp_path, field, row, col, value, want):
    """`bags inspect --check`, training and prompts read bags through read_episode: a NaN, inf or finite
    but huge joint / action used to pass (issue 12)."""
    ep = random_episode(steps=10, size=16)
    getattr(ep, field)[row, col] = value
    with pytest.raises(ValueError, match=f"field '{field}' {want}".replace("(", r"\(").replace(")", r"\)")
                       .replace("+", r"\+")):
        write_episode(tmp_path / "refused", ep)  # never written by us ...
    assert not (tmp_path / "refused").exists()
    b = write_raw_bag(tmp_path / "bad", demo_streams(ep))  # ... but a foreign recorder may
    expect_bag_error(b, f"field '{field}' {want}")


def test_non_bag_paths(tmp_path, bag):
    d = tmp_path / "plain"
    d.mkdir()
    expect_bag_error(d, "not a rosbag2 bag")
    (d / "notes.txt").write_text("hello")
    expect_bag_error(d / "notes.txt", "not a rosbag2 bag")
    expect_bag_error(tmp_path / "nope", "does not exist")
    half = tmp_path / "half"
    shutil.copytree(bag, half)
    (half / "metadata.yaml").unlink()
    expect_bag_error(half, "no metadata.yaml")
    gone = tmp_path / "gone"
    shutil.copytree(bag, gone)
    (gone / "demo_000.mcap").unlink()
    expect_bag_error(gone, "which is missing")
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"not an mcap file at all" * 10)
    expect_bag_error(fake, "cannot open bag")


def test_errors_are_one_bag_error_and_nothing_is_modified(tmp_path, bag):
    """A failing read must leave the bag exactly as it was (content and mtime)."""
    b = tmp_path / "cut"
    shutil.copytree(bag, b)
    data = (b / "demo_000.mcap").read_bytes()
    (b / "demo_000.mcap").write_bytes(data[: len(data) // 2])
    before, before_good = tree_digest(b), tree_digest(bag)
    with pytest.raises(BagError):
        read_episode(b)
    read_episode(bag)
    summarize_bag(bag)
    assert tree_digest(b) == before and tree_digest(bag) == before_good
    assert issubclass(BagError, ValueError)

