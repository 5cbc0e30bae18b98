"""The DDS latency benchmark runs end to end on a tiny case (figures are printed, not asserted)."""
from __future__ import annotations

import json

import pytest

from robossm_ros.bench.ros_latency import main

pytestmark = pytest.mark.ros


def test_latency_bench_reports_node_and_in_process_step(ros_install, tiny_checkpoint, prompt_bags, tmp_path, capsys):
    out = tmp_path / "lat.json"
    rc = main(["--checkpoint", str(tiny_checkpoint), "--bags", *map(str, prompt_bags), "--prefill-counts", "1", "2",
               "--repeat", "1", "--prompt-demos", "2", "--modes", "lockstep", "--duration", "2",
               "--install", str(ros_install), "--json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert [r["demos"] for r in res["prefill"]["rows"]] == [1, 2]
    lat = res["latency_lockstep"]
    assert lat["actions_received"] > 0 and lat["latency_ms_p50"] > 0
    assert lat["in_process_step_ms_p50"] > 0 and lat["compile_step"] is False
    assert lat["in_process_paced_step_ms_p50"] > 0
    # the node's overhead over its own step, and its step against the paced in-process one
    assert all(isinstance(lat[k], float) for k in ("overhead_ms_p50", "overhead_ms_p99", "node_step_vs_paced"))
    assert lat["node_step_vs_paced"] > 0
    printed = capsys.readouterr().out
    assert "in process:" in printed and "overhead = obs->action minus node step" in printed


def test_overhead_is_latency_minus_node_step_over_the_nodes_window():
    """The node's step percentiles cover its last STATS_WINDOW steps: the latencies they are taken from are the
    last STATS_WINDOW too (here a slow start the node's window no longer holds would move p99 by ~490 ms)."""
    import math

    import numpy as np

    from robossm_ros.bench.ros_latency import node_overhead
    from robossm_ros.nodes.sync import STATS_WINDOW

    lat = [500.0] * 50 + [10.0 + i % 10 for i in range(STATS_WINDOW)]
    out = node_overhead(lat, {"step_latency_ms_p50": "8.00", "step_latency_ms_p99": "12.00"})
    assert out["overhead_ms_p50"] == pytest.approx(np.percentile(lat[-STATS_WINDOW:], 50) - 8.0, abs=0.01)
    assert out["overhead_ms_p99"] == pytest.approx(np.percentile(lat[-STATS_WINDOW:], 99) - 12.0, abs=0.01)
    assert all(math.isnan(v) for v in node_overhead(lat, {"step_latency_ms_p50": "nan"}).values())


def test_the_node_is_given_a_resolved_checkpoint():
    """`--checkpoint pretrained:NAME` (the help offers it) was passed on as the path ./pretrained:NAME."""
    from robossm_ros.bench.ros_latency import node_params
    from robossm_ros.models.checkpoint import PRETRAINED_DIR, pretrained_names

    name = pretrained_names()[0]
    params = node_params(f"pretrained:{name}", [], "lockstep", "cpu")
    assert params["checkpoint"] == str((PRETRAINED_DIR / name).resolve())


def test_latency_bench_fails_within_seconds_when_the_node_exits(ros_install, tiny_checkpoint, tmp_path, capsys):
    """A node that cannot start (here: prompt bags of another image size than its checkpoint's) exits at
    once; the bench used to wait 300 s for it to subscribe."""
    import time

    from robossm_ros.data.bag_write import write_episode
    from robossm_ros.data.cli import synthetic_episode

    bag = write_episode(tmp_path / "bag64", synthetic_episode(steps=6, image_size=64, seed=1))
    t0 = time.monotonic()
    rc = main(["--checkpoint", str(tiny_checkpoint), "--bags", str(bag), "--prefill-counts", "--prompt-demos", "1",
               "--modes", "lockstep", "--duration", "2", "--install", str(ros_install)])
    err = capsys.readouterr().err
    assert rc == 1 and "error: policy_node exited" in err and "expected 32x32" in err, err
    assert time.monotonic() - t0 < 120


def test_latency_bench_with_robot_sized_cameras(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    """--camera: the probe plays 640x480 cameras (raw bgr8 and JPEG, best effort, with the shipped Fast DDS
    profile for frames over 512 KB); every observation is answered and the conversion cost is reported
    in process and from the node's diagnostics. In its own process: Fast DDS reads a profile file once,
    when a process creates its first participant."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from robossm_ros.ros.launcher import ros_environment

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "lat_cam.json"
    cmd = [sys.executable, "-m", "robossm_ros.bench.ros_latency", "--fastdds-profile",
           str(root / "config" / "fastdds_large_frames.xml"), "--checkpoint", str(tiny_checkpoint),
           "--bags", *map(str, prompt_bags), "--prefill-counts", "--prompt-demos", "1", "--modes", "lockstep",
           "--duration", "1.5", "--camera", "640x480", "--conversion-frames", "20", "--install", str(ros_install),
           "--out", str(out)]
    env = {k: v for k, v in ros_environment(0, ros_install).items() if k != "ROS_DOMAIN_ID"}
    env["PYTHONPATH"] = os.pathsep.join([str(root), env.get("PYTHONPATH", "")])
    res = subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    assert set(data["conversion"]) >= {"640x480_bgr8", "640x480_jpeg"} and data["conversion"]["640x480_bgr8"]["ms_p50"] > 0
    for fmt in ("bgr8", "jpeg"):
        lat = data[f"latency_lockstep_640x480_{fmt}"]
        assert {c["format"] for c in lat["cameras"].values()} == {fmt}
        assert {c["reliability"] for c in lat["cameras"].values()} == {"best_effort"}
        assert lat["actions_received"] >= 0.9 * lat["observations_sent"] > 0, lat
        assert float(lat["node_diagnostics"]["agentview_convert_ms_p50"]) > 0
    assert "node conversion (640x480 jpeg)" in res.stdout


def test_latency_bench_as_a_robot_style_client(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    """--camera-setup and --joint-layout robot: a 320x240 rgba8 raw agentview and a 400x300 PNG wrist camera,
    joint states reordered with extra joints; every observation is answered (the node matches joints by
    name and decodes both formats)."""
    out = tmp_path / "lat_robot.json"
    rc = main(["--checkpoint", str(tiny_checkpoint), "--bags", *map(str, prompt_bags), "--prefill-counts",
               "--prompt-demos", "1", "--modes", "lockstep", "--duration", "1.5", "--camera-setup",
               "agentview=320x240:rgba8", "wrist=400x300:png", "--joint-layout", "robot", "--conversion-frames", "10",
               "--install", str(ros_install), "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert set(data["conversion"]) == {"image_size", "320x240_rgba8", "400x300_png"}
    lat = data["latency_lockstep_agentview_320x240_rgba8_wrist_400x300_png"]
    assert lat["cameras"]["agentview"] == {"height": 240, "width": 320, "format": "rgba8", "reliability": "reliable"}
    assert lat["cameras"]["wrist"]["format"] == "png" and lat["cameras"]["wrist"]["reliability"] == "best_effort"
    assert lat["joint_layout"] == "robot"
    assert lat["actions_received"] >= 0.9 * lat["observations_sent"] > 0, lat


@pytest.mark.parametrize("items, problem", [
    (["agentview=640x480:rgba8", "agentview=640x480:png"], "each of agentview and wrist once"),
    (["agentview=640x480:tiff", "wrist=640x480:png"], "FORMAT one of"),
    (["agentview=640x480:rgba8", "wrist=0x480:png"], "1..8192 pixels a side"),
    (["agentview=640:rgba8", "wrist=640x480:png"], "must be WxH"),
])
def test_camera_setup_errors_name_the_option(items, problem):
    from robossm_ros.bench.ros_latency import parse_camera_setup

    with pytest.raises(ValueError, match=problem) as exc:
        parse_camera_setup(items)
    assert "--camera-setup" in str(exc.value)


def test_robot_joint_layout_reorders_and_adds_joints():
    from robossm_ros.nodes import convert
    from robossm_ros.ros.camera_spec import EXTRA_JOINTS
    from robossm_ros.ros.latency_probe import joint_state
    import numpy as np

    proprio = np.arange(9, dtype=np.float64) / 10
    msg = joint_state(proprio, 5, "robot")
    assert list(msg.name[:len(EXTRA_JOINTS)]) == list(EXTRA_JOINTS) and len(msg.name) == 13
    assert list(msg.name[len(EXTRA_JOINTS):]) != list(convert.wire_contract().joint_names)
    jp, gr = convert.joint_state_to_arrays(msg, "joint_states")
    assert np.array_equal(np.concatenate([jp, gr]), proprio)


def test_probe_messages_are_made_before_the_run():
    """One (agentview, wrist, joint_states) triple per frame, made up front, so the publishing loop only stamps
    them; robot cameras are cycled through, the joint layout is the one asked for."""
    import numpy as np

    from robossm_ros.nodes import convert
    from robossm_ros.ros.camera_spec import EXTRA_JOINTS
    from robossm_ros.ros.latency_probe import camera_messages, observation_messages

    rng = np.random.default_rng(0)
    frames = {cam: rng.integers(0, 255, (3, 8, 8, 3), dtype=np.uint8) for cam in ("agentview", "wrist")}
    frames["proprio"] = rng.normal(size=(3, 9))
    triples = observation_messages(frames, None, "contract")
    assert len(triples) == 3
    for k, (av, wr, js) in enumerate(triples):
        assert bytes(av.data) == frames["agentview"][k].tobytes() and bytes(wr.data) == frames["wrist"][k].tobytes()
        jp, gr = convert.joint_state_to_arrays(js, "joint_states")
        assert np.allclose(np.concatenate([jp, gr]), frames["proprio"][k])
    cams = {cam: camera_messages(frames[cam], (16, 12), "jpeg", n=2) for cam in ("agentview", "wrist")}
    robot = observation_messages(frames, cams, "robot")
    assert [t[0] for t in robot] == [cams["agentview"][0], cams["agentview"][1], cams["agentview"][0]]
    assert list(robot[0][2].name[:len(EXTRA_JOINTS)]) == list(EXTRA_JOINTS)
    with pytest.raises(ValueError, match="joint layout"):
        observation_messages(frames, None, "sideways")
