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
    assert "in process:" in capsys.readouterr().out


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
    assert set(data["conversion"]) >= {"bgr8", "jpeg"} and data["conversion"]["bgr8"]["ms_p50"] > 0
    for fmt in ("bgr8", "jpeg"):
        lat = data[f"latency_lockstep_640x480_{fmt}"]
        assert lat["camera"]["format"] == fmt and lat["camera"]["reliability"] == "best_effort"
        assert lat["actions_received"] >= 0.9 * lat["observations_sent"] > 0, lat
        assert float(lat["node_diagnostics"]["agentview_convert_ms_p50"]) > 0
    assert "node conversion (640x480 jpeg)" in res.stdout
