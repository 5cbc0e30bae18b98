"""Demo bags: bit-exact round trip, decodability by mcap-ros2-support, foreign bags, every error."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from robossm_ros.data.bag_discovery import find_bags, iter_episodes, read_episodes
from robossm_ros.data.bag_format import BagError, typestore
from robossm_ros.data.bag_integrity import CHECKSUM_KEY
from robossm_ros.data.bag_messages import read_raw_messages
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.bag_write import write_episode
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


@pytest.fixture(scope="module")
def episode() -> Episode:
    return random_episode()


@pytest.fixture()
def bag(tmp_path, episode) -> Path:
    return write_episode(tmp_path / "demo_000", episode)


def tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ foreign bags (ros2 bag record)

def _msg(kind: str, ns: int, **kw):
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
                                        [(s, _msg("image", s, img=f, encoding=encoding)) for s, f in
                                         zip(ep.stamps_ns.tolist(), ep.agentview)]),
        tm.resolve("wrist_image"): ("sensor_msgs/msg/Image",
                                    [(s, _msg("image", s, img=f, encoding=encoding)) for s, f in
                                     zip(ep.stamps_ns.tolist(), ep.wrist)]),
        tm.resolve("joint_states"): ("sensor_msgs/msg/JointState",
                                     [(s, _msg("js", s, names=c.joint_names, values=p)) for s, p in
                                      zip(ep.stamps_ns.tolist(), ep.proprio)]),
        tm.resolve("action"): ("sensor_msgs/msg/JointState",
                               [(s, _msg("js", s, names=c.action_names, values=a)) for s, a in
                                zip(ep.stamps_ns.tolist(), ep.actions)]),
    }
    if with_info:
        ts = typestore()
        m = ts.types[c.demo_info_type](header=_msg("js", int(ep.stamps_ns[0]), names=[], values=[]).header,
                                       suite="s", task="t", language="l", init_state_index=0, success=True)
        out[tm.resolve("demo_info")] = (c.demo_info_type, [(int(ep.stamps_ns[0]), m)])
    if drop:
        del out[tm.resolve(drop)]
    if short:
        ty, ms = out[tm.resolve(short)]
        out[tm.resolve(short)] = (ty, ms[:-1])
    return out


# ------------------------------------------------------------------------------- round trip

def test_round_trip_is_bit_exact(bag, episode):
    back = read_episode(bag)
    assert_same(episode, back)
    assert back.info == episode.info
    # 128 px works the same way (the project's other image size)
    big = random_episode(steps=3, size=128, seed=1)
    assert_same(big, read_episode(write_episode(bag.parent / "big", big), image_size=128))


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


def test_summary_from_index(bag, episode):
    s = summarize_bag(bag)
    assert s.storage == "mcap" and s.compression == "zstd chunks"
    assert s.message_count == 4 * len(episode) + 1
    assert s.duration_ns == episode.stamps_ns[-1] - episode.stamps_ns[0]
    assert s.info == episode.info
    assert ("/camera/wrist/image_raw", "sensor_msgs/msg/Image", len(episode)) in s.topics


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


# ----------------------------------------------------------------------------------- writing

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


# ---------------------------------------------------------------------------------- foreign bags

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
    js_msgs = [(int(s), _msg("js", int(s), names=[names[k] for k in order] + ["head"],
                             values=list(p[order]) + [9.0])) for s, p in zip(js_ns, pos)]
    streams = {
        "/front_cam/color": ("sensor_msgs/msg/Image",
                             [(int(s), _msg("image", int(s), img=f, pad=4)) for s, f in zip(cam_ns, frames)]),
        "/hand_cam/color": ("sensor_msgs/msg/Image",
                            [(int(s), _msg("image", int(s), img=f)) for s, f in zip(cam_ns, wrist)]),
        "/franka/joint_states": ("sensor_msgs/msg/JointState", js_msgs),
        "/teleop/action": ("sensor_msgs/msg/JointState",
                           [(int(s) + 2_000_000, _msg("js", int(s), names=load_contract().action_names,
                                                       values=a)) for s, a in zip(act_ns, actions)]),
        "/tf": ("sensor_msgs/msg/JointState", [(T0, _msg("js", T0, names=[], values=[]))]),  # ignored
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


# ---------------------------------------------------------------------------------------- errors

def _expect(path: Path, match: str, **kwargs) -> BagError:
    with pytest.raises(BagError) as err:
        read_episode(path, **kwargs)
    msg = str(err.value)
    assert str(path) in msg, msg
    assert match in msg, msg
    return err.value


def test_truncated_bag(tmp_path, bag):
    for frac in (0.02, 0.5, 0.999):
        b = tmp_path / f"cut{frac}"
        shutil.copytree(bag, b)
        data = (b / "demo_000.mcap").read_bytes()
        (b / "demo_000.mcap").write_bytes(data[: int(len(data) * frac)])
        _expect(b, "truncated or corrupt")
    empty = tmp_path / "empty"
    shutil.copytree(bag, empty)
    (empty / "demo_000.mcap").write_bytes(b"")
    _expect(empty, "truncated or corrupt")


def test_corrupt_bytes_are_caught(tmp_path, bag):
    data = (bag / "demo_000.mcap").read_bytes()
    caught = 0
    # flip one byte at each of 20 places in the message data (first ~95 % of the file)
    for k, off in enumerate(np.linspace(2000, int(len(data) * 0.95), 20).astype(int)):
        b = tmp_path / f"c{k}"
        shutil.copytree(bag, b)
        bad = bytearray(data)
        bad[off] ^= 0x5A
        (b / "demo_000.mcap").write_bytes(bytes(bad))
        _expect(b, "corrupt")
        caught += 1
    assert caught == 20
    b = tmp_path / "meta"
    shutil.copytree(bag, b)
    (b / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    _expect(b, "metadata.yaml")


def test_missing_topic(tmp_path, episode):
    b = write_raw_bag(tmp_path / "nowrist", demo_streams(episode, drop="wrist_image"))
    _expect(b, "missing topic '/camera/wrist/image_raw' (wrist_image)", info=episode.info)


def test_wrong_type_on_a_topic(tmp_path, episode):
    streams = demo_streams(episode)
    streams["/joint_states"] = streams.pop("/camera/wrist/image_raw")  # images on joint_states
    streams["/camera/wrist/image_raw"] = streams["/camera/agentview/image_raw"]
    b = write_raw_bag(tmp_path / "wrongtype", streams)
    _expect(b, "'/joint_states' (joint_states) has type sensor_msgs/msg/Image, expected sensor_msgs/msg/JointState")


def test_wrong_encoding_and_wrong_size(tmp_path, episode, bag):
    b = write_raw_bag(tmp_path / "bgr", demo_streams(episode, encoding="bgr8"))
    _expect(b, "image encoding 'bgr8', expected 'rgb8'")
    _expect(bag, "images are 64x64 (HxW), expected 128x128", image_size=128)
    _expect(bag, "expected 64x48", image_size=(64, 48))


def test_unequal_stream_lengths(tmp_path, episode):
    b = write_raw_bag(tmp_path / "short", demo_streams(episode, with_info=True, short="joint_states"))
    err = _expect(b, "unequal stream lengths")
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
    _expect(b, f"field '{field}' {want}")


def test_a_symlink_loop_is_searched_once(tmp_path, bag):
    """A directory linking back up the tree used to make find_bags recurse for ever (issue 12)."""
    root = tmp_path / "root"
    (root / "task").mkdir(parents=True)
    shutil.copytree(bag, root / "task" / "demo_000")
    (root / "task" / "loop").symlink_to(root)  # task/loop -> root -> task -> loop -> ...
    (root / "self").symlink_to(root / "self")  # a link to itself (ELOOP)
    (root / "again").symlink_to(root / "task" / "demo_000")  # a second link to a bag already found
    assert find_bags(root) == [root / "again"] or find_bags(root) == [root / "task" / "demo_000"]
    assert len(find_bags([root / "task"])) == 1
    with pytest.raises(BagError, match="no rosbag2 bags found"):
        (tmp_path / "only_loop").mkdir()
        (tmp_path / "only_loop" / "l").symlink_to(tmp_path / "only_loop")
        find_bags(tmp_path / "only_loop")


def test_non_bag_paths(tmp_path, bag):
    d = tmp_path / "plain"
    d.mkdir()
    _expect(d, "not a rosbag2 bag")
    (d / "notes.txt").write_text("hello")
    _expect(d / "notes.txt", "not a rosbag2 bag")
    _expect(tmp_path / "nope", "does not exist")
    half = tmp_path / "half"
    shutil.copytree(bag, half)
    (half / "metadata.yaml").unlink()
    _expect(half, "no metadata.yaml")
    gone = tmp_path / "gone"
    shutil.copytree(bag, gone)
    (gone / "demo_000.mcap").unlink()
    _expect(gone, "which is missing")
    fake = tmp_path / "fake.mcap"
    fake.write_bytes(b"not an mcap file at all" * 10)
    _expect(fake, "cannot open bag")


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


# -------------------------------------------------------------------------------------- many bags

def test_directory_with_one_bad_bag(tmp_path):
    root = tmp_path / "demos"
    eps = [random_episode(steps=4, size=8, seed=s) for s in range(3)]
    for i, ep in enumerate(eps):
        write_episode(root / "task_a" / f"demo_{i:03d}", ep)
    bad = write_episode(root / "task_b" / "demo_000", random_episode(steps=4, size=8, seed=9))
    data = (bad / "demo_000.mcap").read_bytes()
    (bad / "demo_000.mcap").write_bytes(data[:100])
    (root / "task_a" / ".demo_009.tmp-abc").mkdir()  # an in-progress write: invisible
    (root / "README.md").write_text("not a bag")

    with pytest.raises(BagError, match=str(bad)):
        read_episodes(root)
    with pytest.warns(UserWarning, match=f"skipping bad bag {bad}"):
        got = read_episodes(root, skip_bad=True)
    assert len(got) == 3 and got.paths == [root / "task_a" / f"demo_{i:03d}" for i in range(3)]
    for a, b in zip(eps, got):
        assert_same(a, b)
    assert [p for p, _ in got.skipped] == [bad] and "truncated or corrupt" in got.skipped[0][1]

    skipped = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pairs = list(iter_episodes([str(root / "task_*")], skip_bad=True, skipped=skipped))
    assert [p.name for p, _ in pairs] == ["demo_000", "demo_001", "demo_002"] and len(skipped) == 1
    assert find_bags([root / "task_b" / "demo_000", str(root / "task_a" / "demo_00[01]")]) == [
        root / "task_a" / "demo_000", root / "task_a" / "demo_001", root / "task_b" / "demo_000"]
    with pytest.raises(BagError, match="no file or directory matches"):
        find_bags(str(root / "nothing_*"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no rosbag2 bags found"):
        read_episodes(tmp_path / "empty")
    with pytest.raises(BagError, match="no bag could be read"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_episodes(root / "task_b", skip_bad=True)


def test_core_does_not_import_ros():
    code = ("import sys, robossm_ros.data.bag_format, robossm_ros.data.bag_integrity, "
            "robossm_ros.data.bag_write, robossm_ros.data.bag_messages, robossm_ros.data.bag_read, "
            "robossm_ros.data.bag_discovery, robossm_ros.data.bag_summary, robossm_ros.data.cli, "
            "robossm_ros.data.contract; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', 'std_msgs')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2],
                   env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})


def test_checksum_mismatch_is_reported(tmp_path, episode):
    """Generated bags carry per-topic CRCs; a mismatch is reported, never silently accepted."""
    b = write_episode(tmp_path / "x", episode)
    meta = (b / "metadata.yaml").read_text()
    assert CHECKSUM_KEY in meta
    info = yaml.safe_load(meta)
    sums = yaml.safe_load(info["rosbag2_bagfile_information"]["custom_data"][CHECKSUM_KEY])
    assert set(sums) == {"/demo_info", "/camera/agentview/image_raw", "/camera/wrist/image_raw",
                         "/joint_states", "/action"}
    tampered = meta.replace(sums["/action"], "00000000")
    (b / "metadata.yaml").write_text(tampered)
    _expect(b, "'/action': message data fails its CRC32 checksum")


def test_fewer_messages_than_metadata_lists(tmp_path, episode):
    """metadata.yaml is written when a recording closes; a storage file that holds fewer messages
    (a split file replaced, a recording cut short) is reported, not read as a shorter demo."""
    b = write_episode(tmp_path / "x", episode)
    doc = yaml.safe_load((b / "metadata.yaml").read_text())
    for t in doc["rosbag2_bagfile_information"]["topics_with_message_count"]:
        if t["topic_metadata"]["name"] == "/joint_states":
            t["message_count"] = 31
    (b / "metadata.yaml").write_text(yaml.safe_dump(doc))
    _expect(b, "'/joint_states': metadata.yaml lists 31 messages but the storage file holds 30")


def test_raw_messages_for_players(tmp_path, episode, bag):
    """read_raw_messages: the undecoded CDR bytes a player republishes, in log order, checked like
    read_episode (missing topic, checksum) but never decoded."""
    loc, msgs = read_raw_messages(bag)
    assert loc == bag
    T = len(episode)
    roles = [r for _, r, _ in msgs]
    assert {r: roles.count(r) for r in set(roles)} == {r: T for r in
                                                      ("agentview_image", "wrist_image", "joint_states", "action")}
    assert [t for t, _, _ in msgs] == sorted(t for t, _, _ in msgs)
    store = typestore()
    first_action = next(raw for _, r, raw in msgs if r == "action")
    assert np.array_equal(store.deserialize_cdr(first_action, "sensor_msgs/msg/JointState").position,
                          episode.actions[0])
    _, only = read_raw_messages(bag, roles=["action"])
    assert len(only) == T and {r for _, r, _ in only} == {"action"}
    # the checks of read_episode hold here too
    b = write_raw_bag(tmp_path / "nowrist", demo_streams(episode, drop="wrist_image"))
    with pytest.raises(BagError, match=r"missing topic '/camera/wrist/image_raw' \(wrist_image\).*--topic"):
        read_raw_messages(b, hint="Use --topic.")
    b = write_episode(tmp_path / "x", episode)
    meta = (b / "metadata.yaml").read_text()
    sums = yaml.safe_load(yaml.safe_load(meta)["rosbag2_bagfile_information"]["custom_data"][CHECKSUM_KEY])
    (b / "metadata.yaml").write_text(meta.replace(sums["/joint_states"], "00000000"))
    with pytest.raises(BagError, match="'/joint_states': message data fails its CRC32"):
        read_raw_messages(b)
