"""`robossm bench train` end to end on a tiny case: rows for both paths, every part timed."""
import json

from robossm_ros.bench import train


def test_bench_train_rows(tmp_path):
    out = tmp_path / "rows.json"
    rows = train.run(models=("robossm", "icrt"), configs=("tiny",), threads=1, reps=1, baseline_reps=1,
                     demo_len=12, json_path=str(out), end_to_end_fused=True)
    assert json.loads(out.read_text()) == rows
    assert [(r["model"], r["path"]) for r in rows] == [("robossm", "baseline"), ("robossm", "fast"),
                                                       ("icrt", "baseline"), ("icrt", "fast")]
    for r in rows:
        assert r["threads"] == 1 and r["config"] == "tiny" and r["T"] == 36
        for key in ("step_s", "encoder_fwd_bwd_s", "data_s", "backbone_fwd_bwd_s", "head_loss_s", "optimizer_s"):
            assert r[key] > 0, key
        assert (r["scan_fwd_bwd_s"] is None) == (r["model"] == "icrt")
    assert rows[1]["encoder"] == "frozen" and rows[0]["encoder"] == "end_to_end"
    assert rows[0]["scan"] == "blockwise" and rows[1]["end_to_end_fused_step_s"] > 0


def test_bench_prefill_fresh_processes(tmp_path):
    from robossm_ros.bench import prefill

    rows = prefill.run(paths=("blockwise", "fused"), demos=2, demo_len=8, reps=1, threads=1,
                       json_path=str(tmp_path / "p.json"))
    assert [r["path"] for r in rows] == ["blockwise", "fused"]
    for r in rows:
        assert r["first_prefill_s"] > 0 and r["warm_prefill_s"] > 0 and r["prompt_steps"] == 16
