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
               "--install", str(ros_install), "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert [r["demos"] for r in res["prefill"]["rows"]] == [1, 2]
    lat = res["latency_lockstep"]
    assert lat["actions_received"] > 0 and lat["latency_ms_p50"] > 0
    assert lat["in_process_step_ms_p50"] > 0 and lat["compile_step"] is False
    assert lat["in_process_paced_step_ms_p50"] > 0
    assert "in process:" in capsys.readouterr().out


def test_latency_bench_with_robot_sized_cameras(ros_install, tiny_checkpoint, prompt_bags, tmp_path, capsys,
                                               monkeypatch):
    """--camera: the probe plays 640x480 cameras (raw bgr8 and JPEG, best effort, with the shipped Fast DDS
    profile for frames over 512 KB); every observation is answered and the conversion cost is reported
    in process and from the node's diagnostics."""
    from pathlib import Path

    profile = Path(__file__).resolve().parents[2] / "config" / "fastdds_large_frames.xml"
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", str(profile))  # restored after the test
    out = tmp_path / "lat_cam.json"
    rc = main(["--fastdds-profile", str(profile), "--checkpoint", str(tiny_checkpoint), "--bags", *map(str, prompt_bags), "--prefill-counts",
               "--prompt-demos", "1", "--modes", "lockstep", "--duration", "1.5", "--camera", "640x480",
               "--conversion-frames", "20", "--install", str(ros_install), "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    res = json.loads(out.read_text())
    assert set(res["conversion"]) >= {"bgr8", "jpeg"} and res["conversion"]["bgr8"]["ms_p50"] > 0
    for fmt in ("bgr8", "jpeg"):
        lat = res[f"latency_lockstep_640x480_{fmt}"]
        assert lat["camera"]["format"] == fmt and lat["camera"]["reliability"] == "best_effort"
        assert lat["actions_received"] >= 0.9 * lat["observations_sent"] > 0, lat
        assert float(lat["node_diagnostics"]["agentview_convert_ms_p50"]) > 0
    assert "node conversion (640x480 jpeg)" in capsys.readouterr().out
