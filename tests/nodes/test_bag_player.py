"""`robossm bags play` (the installed executable) publishes a bag's raw CDR bytes with its timing."""
from __future__ import annotations

import subprocess
import time

import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.contract import REQUIRED_ROLES, TopicMap, load_contract
from robossm_ros.ros.launcher import DomainLease, resolve_executable, ros_environment

pytestmark = pytest.mark.ros


def _bag_messages(bag):
    from rosbags.rosbag2 import Reader

    out = {}
    with Reader(bag) as r:
        for conn, log_ns, raw in r.messages():
            out.setdefault(conn.topic, []).append((log_ns, bytes(raw)))
    return out


def test_play_publishes_bag_bytes_exactly_with_timing(tmp_path, ros_install):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image, JointState

    from .rosutil import TestNode, wait_for

    ep = synthetic_episode(steps=12, image_size=16, seed=3)
    bag = write_episode(tmp_path / "demo", ep)
    expected = _bag_messages(bag)
    contract = load_contract()
    resolved = TopicMap().resolved()
    with DomainLease() as lease, TestNode(lease.domain_id) as t:
        got = {role: [] for role in REQUIRED_ROLES}
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        for role in REQUIRED_ROLES:
            cls = Image if "image" in role else JointState
            t.node.create_subscription(cls, contract.topics[role].name,
                                       lambda raw, r=role: got[r].append((time.monotonic(), bytes(raw))),
                                       qos, raw=True)
        env = ros_environment(lease.domain_id, ros_install)
        exe = resolve_executable("robossm", env)
        res = subprocess.run([str(exe), "bags", "play", str(bag), "--wait-timeout", "30"], env=env,
                             capture_output=True, text=True, timeout=90)
        assert res.returncode == 0, res.stdout + res.stderr
        assert "played 48 messages" in res.stdout
        wait_for(lambda: all(len(v) == len(ep) for v in got.values()), 10, "all messages")
    for role in REQUIRED_ROLES:
        want = [raw for _, raw in expected[resolved[role]]]
        assert [raw for _, raw in got[role]] == want, f"{role}: received bytes differ from the bag"
    # original timing: 12 steps at 20 Hz span 0.55 s
    recv = [ts for ts, _ in got["action"]]
    assert 0.45 < recv[-1] - recv[0] < 2.0


def test_play_reports_bad_bag(tmp_path, ros_install):
    env = ros_environment(0, ros_install)
    exe = resolve_executable("robossm", env)
    (tmp_path / "notabag").mkdir()
    res = subprocess.run([str(exe), "bags", "play", str(tmp_path / "notabag")], env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "not a rosbag2 bag" in res.stderr
