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
