"""`robossm bench runtime|scan|roofline` run end to end at tiny sizes and write valid JSON (no timing asserted)."""
import json
import math

import pytest

from robossm_ros.cli import main

REQUIRED = {"model": str, "prompt_demos": int, "prefill_s": float, "step_ms_median": float, "step_ms_p99": float,
            "total_s": float}


def test_runtime_writes_rows_for_both_models(tmp_path, capsys):
    out = tmp_path / "rt" / "runtime.json"
    rc = main(["bench", "runtime", "--preset", "tiny", "--prompt-demos", "1,3", "--steps", "4", "--demo-len", "5",
               "--no-compile", "--json", str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    assert {(r["model"], r["prompt_demos"]) for r in rows} == {(m, n) for m in ("robossm", "icrt") for n in (1, 3)}
    for r in rows:
        for key, typ in REQUIRED.items():
            assert isinstance(r[key], typ), (key, r[key])
        assert all(math.isfinite(r[k]) and r[k] > 0 for k in ("prefill_s", "step_ms_median", "step_ms_p99", "total_s"))
        assert r["step_ms_p99"] >= r["step_ms_median"]
        assert r["total_s"] >= r["prefill_s"]
        assert r["prompt_steps"] == 5 * r["prompt_demos"]
        assert r["prefill_gflop"] > r["backbone_gflop"] > 0
    text = capsys.readouterr().out
    assert "ICRT/RoboSSM" in text and "roofline" in text and "memory traffic per backbone step" in text
    by = {(r["model"], r["prompt_demos"]): r for r in rows}
    # ICRT's step reads its KV cache, which grows with the prompt; RoboSSM's state does not grow
    assert by["icrt", 3]["backbone_step_mb"] > by["icrt", 1]["backbone_step_mb"]
    assert by["robossm", 3]["backbone_step_mb"] == by["robossm", 1]["backbone_step_mb"] > 0


def test_step_traffic_counts_weights_and_the_used_kv_cache():
    import torch

    from robossm_ros.bench.runtime import random_episodes, step_traffic_mb
    from robossm_ros.models import ICRTConfig, ICRTPolicy

    p = ICRTPolicy(ICRTConfig.from_name("tiny")).eval()
    c = p.config
    state = p.prefill(random_episodes(2, 7, c.encoder.image_size, 0))
    weights = sum(t.numel() * 4 for t in p.backbone.parameters())
    kv = 2 * c.n_layer * c.d_model * 14 * 4  # K and V of 14 tokens per layer, float32
    assert step_traffic_mb(p, state) == pytest.approx((weights + kv) / 1e6)
    assert torch.is_tensor(state.backbone.k)


def test_scan_and_roofline_subcommands(tmp_path, capsys):
    out = tmp_path / "scan.json"
    rc = main(["bench", "scan", "--infer-steps", "40", "--train-steps", "20", "--train-batch", "2", "--d-inner", "16",
               "--d-state", "4", "--no-compile", "--json", str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    assert {r["mode"] for r in rows} == {"infer", "train"} and {r["scan"] for r in rows} == {"fused", "blockwise", "chunked"}
    assert main(["bench", "roofline"]) == 0
    assert "GFLOP/s" in capsys.readouterr().out


@pytest.mark.parametrize("bad", [["--prompt-demos", "0"], ["--prompt-demos", "a,b"], ["--steps", "-3"]])
def test_bad_arguments_exit_with_usage_error(bad):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "runtime", *bad])
    assert exc.value.code == 2
