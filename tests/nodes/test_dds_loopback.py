"""DDS stays on loopback from every entry point that calls rclpy.init itself (issue 12, item 1).

The processes run with ROS_AUTOMATIC_DISCOVERY_RANGE *unset*. So that a regression can never put a
participant on the network, ``rclpy.init`` is replaced in them by a stub that records the range the
process would hand to rcl at that moment (rcl reads the variable at init) and stops there: no DDS
participant is ever created by this test.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

from robossm_ros.nodes.discovery import DISCOVERY_RANGE_VAR, default_local_discovery

from .conftest import TINY_IMAGE

_SCRIPT = r'''
import json, os, sys
import numpy as np
import rclpy

VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
seen = {}
current = None

class StubStop(RuntimeError):
    pass

def stub_init(*args, **kwargs):
    seen[current] = os.environ.get(VAR)
    raise StubStop("stub rclpy.init: this test starts no DDS participant")

rclpy.init = stub_init

def run(name, fn, preset=None):
    global current
    current = name
    os.environ.pop(VAR, None)
    if preset is not None:
        os.environ[VAR] = preset
    try:
        fn()
    except StubStop:
        pass
    seen.setdefault(name, "rclpy.init never reached")

ckpt, bag = sys.argv[1], sys.argv[2]

# the main job: `robossm eval --over-ros` (its parent process, the orchestrator); the node processes
# are not started (their environment comes from the launcher, tested in tests/ros/test_launcher.py)
from robossm_ros.ros import launcher

class FakeProcess:
    name, log_path, proc = "fake", "", None
    def alive(self): return True
    def log_text(self): return ""
    def stop(self, grace_s=0): return 0

launcher.Launcher.start = lambda self, *a, **k: FakeProcess()
launcher.Launcher.stop_all = lambda self, grace_s=0: {}
from robossm_ros.cli import main as robossm_main
run("eval --over-ros", lambda: robossm_main(["eval", "--over-ros", "--checkpoint", ckpt, "--prompt-bags", bag,
                                             "--init-state", "0"]))

from robossm_ros.nodes.spin import spin_node
run("policy_node/sim_bridge_node (spin_node)", lambda: spin_node(lambda: None, "stub_node", []))
run("spin_node with SUBNET chosen", lambda: spin_node(lambda: None, "stub_node", []), preset="SUBNET")

from robossm_ros.nodes import bag_player
run("bags play", lambda: bag_player.main([bag, "--wait-timeout", "0"]))

from robossm_ros.ros.latency_probe import probe
S = int(sys.argv[3])
frames = {"agentview": np.zeros((1, S, S, 3), np.uint8), "wrist": np.zeros((1, S, S, 3), np.uint8),
          "proprio": np.zeros((1, 9))}
run("latency probe", lambda: probe(1, frames, 20.0, 1.0, "lockstep"))
print("SEEN=" + json.dumps(seen))
'''


def test_default_local_discovery_keeps_an_explicit_choice():
    env = {}
    assert default_local_discovery(env) == "LOCALHOST" and env[DISCOVERY_RANGE_VAR] == "LOCALHOST"
    env = {DISCOVERY_RANGE_VAR: " "}
    assert default_local_discovery(env) == "LOCALHOST"
    env = {DISCOVERY_RANGE_VAR: "SUBNET"}  # a user who wants other machines says so
    assert default_local_discovery(env) == "SUBNET"


def test_every_entry_point_initialises_rclpy_on_loopback(tiny_checkpoint, prompt_bags, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in (DISCOVERY_RANGE_VAR, "ROS_LOCALHOST_ONLY")}
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(tiny_checkpoint), str(prompt_bags[0]), str(TINY_IMAGE)],
                         env=env, cwd=tmp_path, capture_output=True, text=True, timeout=180)
    line = [ln for ln in res.stdout.splitlines() if ln.startswith("SEEN=")]
    assert line, f"rc {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    seen = json.loads(line[0][len("SEEN="):])
    assert seen == {
        "eval --over-ros": "LOCALHOST",
        "policy_node/sim_bridge_node (spin_node)": "LOCALHOST",
        "spin_node with SUBNET chosen": "SUBNET",
        "bags play": "LOCALHOST",
        "latency probe": "LOCALHOST",
    }, res.stderr[-3000:]
