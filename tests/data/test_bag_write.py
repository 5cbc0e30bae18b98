"""Writing demo bags: rosbag2 layout and metadata, decodability by mcap-ros2-support, atomic and
refusing writes."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from robossm_ros.data.bag_format import typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.contract import load_contract
from tests.data.bag_helpers import T0, assert_same, random_episode, tree_digest


def test_bag_layout_metadata_and_stamps(bag, episode):
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["demo_000.mcap", "metadata.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # every key rosbag2 (Jazzy, metadata version 9) writes
    for key in ("version", "storage_identifier", "duration", "starting_time", "message_count",
                "topics_with_message_count", "compression_format", "compression_mode",
                "relative_file_paths", "files", "custom_data", "ros_distro"):
        assert key in info, key
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["demo_000.mcap"]
    T = len(episode)
    assert info["message_count"] == 4 * T + 1
    assert info["starting_time"]["nanoseconds_since_epoch"] == episode.stamps_ns[0]
    assert info["duration"]["nanoseconds"] == episode.stamps_ns[-1] - episode.stamps_ns[0]
    c = load_contract()
    by_name = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert "/" + c.topics["object_poses"].name not in by_name  # optional: only episodes with poses
    for role, spec in c.topics.items():
        if role == "object_poses":
            continue
        t = by_name["/" + spec.name]
        assert t["topic_metadata"]["type"] == spec.type
        assert t["message_count"] == (1 if role == "demo_info" else T)
        assert t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    qos = by_name["/demo_info"]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["durability"] == "transient_local" and qos[0]["depth"] == 1  # latched
    # zstd-compressed chunks, log time == header stamp == episode stamp for every stream message
    with open(bag / "demo_000.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.chunk_indexes and {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        stamps = {}
        for _, channel, message in reader.iter_messages():
            stamps.setdefault(channel.topic, []).append(message.log_time)
    for topic, got in stamps.items():
        assert got == (episode.stamps_ns[:1] if topic == "/demo_info" else episode.stamps_ns).tolist()


def test_mcap_ros2_support_decodes_every_message(bag, episode):
    seen = {}
    with open(bag / "demo_000.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            i = seen.get(channel.topic, 0)
            seen[channel.topic] = i + 1
            if schema.name == "sensor_msgs/msg/Image":
                frames = episode.agentview if "agentview" in channel.topic else episode.wrist
                assert (msg.encoding, msg.height, msg.width, msg.step) == ("rgb8", 64, 64, 192)
                assert bytes(msg.data) == frames[i].tobytes()
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == episode.stamps_ns[i]
            elif channel.topic == "/joint_states":
                assert list(msg.name) == list(load_contract().joint_names)
                assert np.array_equal(np.asarray(msg.position), episode.proprio[i])
            elif channel.topic == "/action":
                assert list(msg.name) == ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]
                assert np.array_equal(np.asarray(msg.position), episode.actions[i])
            else:
                assert schema.name == "robossm_ros_msgs/msg/DemoInfo"
                assert (msg.suite, msg.task, msg.language, msg.init_state_index, msg.success) == (
                    "libero_object", episode.info.task, episode.info.language, 17, True)
    T = len(episode)
    assert seen == {"/demo_info": 1, "/camera/agentview/image_raw": T, "/camera/wrist/image_raw": T,
                    "/joint_states": T, "/action": T}


def test_write_refuses_to_overwrite_unless_asked(bag, episode):
    before = tree_digest(bag)
    with pytest.raises(FileExistsError, match="already exists"):
        write_episode(bag, episode)
    assert tree_digest(bag) == before
    other = random_episode(steps=5, seed=3)
    write_episode(bag, other, overwrite=True)
    assert_same(other, read_episode(bag))
    assert sorted(p.name for p in bag.parent.iterdir()) == ["demo_000"]  # no temporaries left
    plain = bag.parent / "not_a_bag"
    plain.mkdir()
    (plain / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not a rosbag2 bag"):
        write_episode(plain, episode, overwrite=True)
    assert (plain / "notes.txt").read_text() == "keep me"


def test_write_is_atomic_on_failure(tmp_path, episode, monkeypatch):
    store = typestore()
    real = store.serialize_cdr
    calls = []

    def failing(msg, typename):
        calls.append(typename)
        if len(calls) == 50:  # well into the bag: chunks and the .mcap file already exist
            raise OSError("disk full (simulated)")
        return real(msg, typename)

    monkeypatch.setattr(store, "serialize_cdr", failing)
    with pytest.raises(OSError, match="disk full"):
        write_episode(tmp_path / "demo_001", episode)
    assert len(calls) == 50
    assert list(tmp_path.iterdir()) == []  # neither the bag nor its hidden temporary


def test_write_rejects_bad_episodes(tmp_path, episode):
    bad = random_episode(steps=4)
    bad.stamps_ns = bad.stamps_ns[[0, 2, 1, 3]]
    with pytest.raises(ValueError, match="strictly increasing"):
        write_episode(tmp_path / "a", bad)
    bad = random_episode(steps=4)
    bad.actions = bad.actions[:3]
    with pytest.raises(ValueError, match="unequal stream lengths"):
        write_episode(tmp_path / "b", bad)
    bad = random_episode(steps=4)
    bad.stamps_ns = bad.stamps_ns - T0 - 10**9
    with pytest.raises(ValueError, match="stamps_ns must lie in"):
        write_episode(tmp_path / "c", bad)
    assert list(tmp_path.iterdir()) == []

