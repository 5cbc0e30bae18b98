"""`robossm bags inspect | play | bench`."""
from __future__ import annotations

import json
import re
import shutil
import sys
import types

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from robossm_ros.cli import main
from robossm_ros.data.bag_format import typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode


def _foreign_bag(path):
    """A recording without demo_info (one camera topic only is enough for inspect)."""
    ts = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/scan_cam", "sensor_msgs/msg/Image", typestore=ts)
        for i in range(3):
            msg = ts.types["sensor_msgs/msg/Image"](
                header=ts.types["std_msgs/msg/Header"](
                    stamp=ts.types["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id=""),
                height=1, width=1, encoding="rgb8", is_bigendian=0, step=3, data=np.zeros(3, np.uint8))
            w.write(c, i * 10**9, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    return path


def test_synthetic_episode_is_deterministic_and_valid():
    a, b = synthetic_episode(12, 32, seed=4), synthetic_episode(12, 32, seed=4)
    assert a.validate() is a and a.agentview.shape == (12, 32, 32, 3)
    assert a.agentview.tobytes() == b.agentview.tobytes() and np.array_equal(a.actions, b.actions)
    assert np.all(np.abs(a.actions) <= 1) and np.all(np.diff(a.stamps_ns) == 50_000_000)
    assert synthetic_episode(12, 32, seed=5).agentview.tobytes() != a.agentview.tobytes()
    clean = synthetic_episode(12, 32, seed=4, noise=0)
    assert 0 < np.abs(clean.agentview.astype(int) - a.agentview).mean() < 5


def test_inspect_prints_topics_counts_duration_and_task(tmp_path, capsys):
    ep = synthetic_episode(30, 16, seed=1)
    bag = write_episode(tmp_path / "demos" / "demo_000", ep)
    foreign = _foreign_bag(tmp_path / "demos" / "recorded")
    assert main(["bags", "inspect", str(tmp_path / "demos"), "--check"]) == 1  # the foreign one fails --check
    out, err = capsys.readouterr()
    assert f"bag: {bag}" in out
    assert re.search(r"/camera/agentview/image_raw\s+sensor_msgs/msg/Image\s+30", out)
    assert re.search(r"/demo_info\s+robossm_ros_msgs/msg/DemoInfo\s+1", out)
    assert re.search(r"/joint_states\s+sensor_msgs/msg/JointState\s+30", out)
    assert "121 messages, duration 1.450 s" in out and "zstd chunks" in out
    assert f"task: {ep.info.task}" in out and f"language: {ep.info.language}" in out
    assert "check: OK: 30 steps, images 16x16" in out
    assert f"{foreign}: missing topic '/camera/agentview/image_raw'" in err
    assert f"bag: {foreign}" in out and "check: FAILED" in out  # its summary is still printed

    assert main(["bags", "inspect", str(foreign)]) == 0
    out, _ = capsys.readouterr()
    assert "demo_info: none" in out and re.search(r"/scan_cam\s+sensor_msgs/msg/Image\s+3", out)

    assert main(["bags", "inspect", "--json", str(bag)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["message_count"] == 121 and rows[0]["info"]["task"] == ep.info.task

    assert main(["bags", "inspect", str(tmp_path / "missing")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert main(["bags", "inspect", str(bag), "--topic", "camera=/x"]) == 1
    assert "unknown role 'camera'" in capsys.readouterr().err


def test_inspect_with_topic_overrides(tmp_path, capsys):
    from robossm_ros.data.contract import TopicMap

    ep = synthetic_episode(5, 8)
    bag = write_episode(tmp_path / "b", ep, topics=TopicMap(demo_info="meta/info"))
    assert main(["bags", "inspect", str(bag), "--topic", "demo_info=meta/info", "--check"]) == 0
    out = capsys.readouterr().out
    assert f"task: {ep.info.task}" in out and "check: OK: 5 steps" in out


def test_play_delegates_to_bag_player(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "robossm_ros.nodes.bag_player", None)  # as if absent
    assert main(["bags", "play", "some_bag"]) == 1
    assert "robossm_ros.nodes.bag_player" in capsys.readouterr().err
    got = []
    fake = types.ModuleType("robossm_ros.nodes.bag_player")
    fake.main = lambda argv: got.append(argv) or 0
    monkeypatch.setitem(sys.modules, "robossm_ros.nodes.bag_player", fake)
    assert main(["bags", "play", "bag_a", "--rate", "2", "--help"]) == 0
    assert got == [["bag_a", "--rate", "2", "--help"]]


def test_bench_writes_reads_and_reports_throughput(tmp_path, capsys):
    out_dir = tmp_path / "bench"
    assert main(["bags", "bench", str(out_dir), "--synthetic", "2", "--steps", "10", "--image-size", "16"]) == 0
    out = capsys.readouterr().out
    w = re.search(r"write: 2 episodes x 10 steps at 16 px \(noise 3\): ([\d.]+) MB .* = ([\d.]+) MB/s, "
                  r"([\d.]+) episodes/s", out)
    r = re.search(r"read: 2 episodes, 20 steps, .* = ([\d.]+) MB/s on disk, ([\d.]+) MB/s decoded, "
                  r"([\d.]+) episodes/s", out)
    assert w and r, out
    assert float(w.group(1)) > 0 and float(r.group(3)) > 0
    assert read_episode(out_dir / "synthetic_001").agentview.tobytes() == \
        synthetic_episode(10, 16, seed=1).agentview.tobytes()
    # --synthetic never writes into a directory that has something in it
    assert main(["bags", "bench", str(out_dir), "--synthetic", "1"]) == 1
    assert "needs an empty or new directory" in capsys.readouterr().err
    # a read-only bench over existing bags; a bad bag is an error naming it
    assert main(["bags", "bench", str(out_dir), "--repeat", "2"]) == 0
    assert "median of 2" in capsys.readouterr().out
    shutil.rmtree(out_dir / "synthetic_000")
    (out_dir / "synthetic_001" / "synthetic_001.mcap").write_bytes(b"\x89MCAP0\r\n")
    assert main(["bags", "bench", str(out_dir)]) == 1
    assert "synthetic_001" in capsys.readouterr().err
