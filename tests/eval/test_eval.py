import dataclasses
import json

import numpy as np
import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.eval import report
from robossm_ros.eval.protocol import Point, ResultsFile, select_init_states, select_prompt
from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, save_policy

TASK = "pick_up_the_tomato_sauce_and_place_it_in_the_basket"


def _point(**kw):
    base = dict(model="m", checkpoint="c", suite="libero_object", task=TASK, prompt_demos=2)
    return Point(**{**base, **kw})


def test_prompt_and_init_states_are_seeded_and_disjoint(tmp_path):
    pool = [tmp_path / f"demo_{i:03d}" for i in range(10)]
    init_of = {p: i for i, p in enumerate(pool)}
    a = select_prompt(pool, init_of, _point(prompt_demos=4, seed=0))
    assert a == select_prompt(pool, init_of, _point(prompt_demos=4, seed=0))
    assert a != select_prompt(pool, init_of, _point(prompt_demos=4, seed=1))
    assert len(set(a)) == 4
    inits = select_init_states(50, set(range(10)), 20, _point(seed=0))
    assert len(set(inits)) == 20 and not set(inits) & set(range(10))
    # the init states depend on (task, seed) only: every N_test / gamma is evaluated on the same scenes
    assert inits == select_init_states(50, set(range(10)), 20, _point(seed=0, prompt_demos=8, gamma=0.5))
    with pytest.raises(ValueError, match="prompt_demos=11 needs"):
        select_prompt(pool, init_of, _point(prompt_demos=11))
    with pytest.raises(ValueError, match="45 episodes requested"):
        select_init_states(50, set(range(10)), 45, _point())


def test_results_file_resumes_and_ignores_torn_line(tmp_path):
    path = tmp_path / "episodes.jsonl"
    r = ResultsFile(path)
    p = _point()
    r.append(p, 0, {"success": True, "score": 1.0, "steps": 3}, {})
    with open(path, "a") as f:
        f.write('{"point": "torn')  # an interrupted write
    again = ResultsFile(path)
    assert again.has(p, 0) and not again.has(p, 1) and len(again.rows) == 1
    # the next record starts on a fresh line: it is not glued onto the torn one (issue 12)
    again.append(p, 1, {"success": False, "score": 0.0, "steps": 5}, {})
    third = ResultsFile(path)
    assert third.has(p, 0) and third.has(p, 1) and len(third.rows) == 2
    assert path.read_text().splitlines()[1] == '{"point": "torn'


def test_summary_mean_std_over_seeds():
    rows = [{"model": "a", "prompt_demos": 2, "seed": s, "score": float(v)}
            for s, vals in enumerate([[1, 1, 0, 0], [1, 0, 0, 0]]) for v in vals]
    (row,) = report.summarize(rows, "prompt_demos")
    assert row["rate_mean"] == pytest.approx(37.5) and row["rate_std"] == pytest.approx(12.5)
    assert row["episodes"] == 8 and row["seeds"] == 2


@pytest.mark.sim
def test_evaluate_in_libero_writes_traceable_results_and_resumes(tmp_path):
    from robossm_ros.eval.runner import evaluate

    bags = tmp_path / "bags"
    for i in range(3):
        ep = synthetic_episode(steps=10, image_size=64, seed=i, noise=0)
        ep.info = dataclasses.replace(ep.info, suite="libero_object", task=TASK, init_state_index=i)
        write_episode(bags / TASK / f"demo_{i:03d}", ep)
    policy = RoboSSMPolicy(RoboSSMConfig.from_name("tiny", encoder={**RoboSSMConfig.PRESETS["tiny"]["encoder"],
                                                                    "image_size": 64}))
    policy.set_normalization({"proprio": {"mean": np.zeros(9), "std": np.ones(9)},
                              "actions": {"mean": np.zeros(7), "std": np.full(7, 0.3)}})
    ckpt = save_policy(policy, tmp_path / "ckpt")
    point = Point("tiny", str(ckpt), "libero_object", TASK, prompt_demos=2, seed=0)
    res = evaluate([point], bags, tmp_path / "out" / "episodes.jsonl", episodes=2, max_steps=4, quiet=True,
                   videos=1, tsne=1)
    assert len(res.rows) == 2
    first = min(res.rows, key=lambda r: r["episode"])
    assert first["video"].endswith(".gif") and first["tsne"].endswith(".png")
    import imageio.v3 as iio

    assert iio.imread(first["video"]).shape[0] == 5  # reset frame + 4 steps
    assert (tmp_path / "out" / "tsne").is_dir()
    for row in res.rows:
        assert row["steps"] == 4 and row["success"] is False and row["init_state"] not in (0, 1, 2)
        assert len(row["checkpoint_sha256"]) == 16 and len(row["prompt_bags"]) == 2
    again = evaluate([point], bags, tmp_path / "out" / "episodes.jsonl", episodes=2, max_steps=4, quiet=True)
    assert len(again.rows) == 2  # nothing re-run
    lines = (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["task"] == TASK


def test_jobs_run_in_rounds_so_a_stopped_evaluation_stays_comparable():
    from robossm_ros.eval.runner import in_rounds

    pts = [Point(m, "ck", "libero_object", t, n) for m in ("robossm", "icrt") for t in ("A", "B") for n in (1, 8)]
    jobs = [(p, e) for p in pts for e in range(12)]
    got = in_rounds(jobs, pts, round_size=5)
    assert sorted(got, key=str) == sorted(jobs, key=str)
    first = got[: 5 * len(pts)]  # the first round: episodes 0-4 of every point
    assert {(p, e) for p, e in first} == {(p, e) for p in pts for e in range(5)}
    tasks = [p.task for p, _ in first]
    assert tasks == sorted(tasks)  # grouped by task within the round
    assert [e for p, e in got if p == pts[0]] == list(range(12))  # each point's episodes in order


def test_cli_too_few_prompt_bags_is_a_clear_error(tmp_path, capsys):
    from robossm_ros.cli import main

    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    (tmp_path / "bags").mkdir()
    rc = main(["eval", "--checkpoint", f"m={ckpt}", "--bags", str(tmp_path / "bags"), "--tasks", TASK,
               "--prompt-demos", "2", "--seeds", "0", "--episodes", "1", "--out", str(tmp_path / "out")])
    assert rc == 1 and "no rosbag2 bags found" in capsys.readouterr().err
    write_episode(tmp_path / "bags" / "other", synthetic_episode(steps=5, image_size=32, seed=1))
    rc = main(["eval", "--checkpoint", f"m={ckpt}", "--bags", str(tmp_path / "bags"), "--tasks", TASK,
               "--prompt-demos", "2", "--seeds", "0", "--episodes", "1", "--out", str(tmp_path / "out")])
    assert rc == 1
    err = capsys.readouterr().err
    assert f"robossm eval: task {TASK!r}: 0 demonstration bags available, prompt_demos=2" in err
    rc = main(["eval", "--checkpoint", f"m={ckpt}", "--bags", str(tmp_path / "bags"), "--tasks", TASK,
               "--prompt-demos", "1", "--seeds", "0", "--episodes", "1", "--threads", "0",
               "--out", str(tmp_path / "out")])
    assert rc == 1 and "--threads must be at least 1, got 0" in capsys.readouterr().err


def test_cli_bad_checkpoint_is_one_line_not_a_traceback(tmp_path, capsys):
    """A missing, invalid or future-format checkpoint: `robossm eval` exits 1 with one line naming the
    file (its config.json used to be read before the error handling: a traceback)."""
    import json

    from robossm_ros.cli import main

    (tmp_path / "bags").mkdir()
    good = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    broken = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "broken")
    (broken / "config.json").write_text("{not json")
    future = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "future")
    meta = json.loads((future / "config.json").read_text())
    (future / "config.json").write_text(json.dumps(meta | {"format_version": 99}))
    cases = {tmp_path / "missing": "not a checkpoint directory", broken: "not valid JSON",
             future: "'format_version' is 99"}
    for ckpt, why in cases.items():
        for spec in (str(ckpt), f"m={ckpt}"):
            rc = main(["eval", "--checkpoint", spec, "--checkpoint", f"ok={good}", "--bags", str(tmp_path / "bags"),
                       "--tasks", TASK, "--seeds", "0", "--episodes", "1", "--out", str(tmp_path / "out")])
            err = capsys.readouterr().err
            assert rc == 1 and "Traceback" not in err, err
            assert err.startswith("robossm eval: ") and str(ckpt) in err and why in err, err
            assert len(err.strip().splitlines()) == 1, err
    rc = main(["eval", "--checkpoint", str(good), "--bags", str(tmp_path / "bags"), "--preset", "nope"])
    assert rc == 2 and "unknown preset 'nope'" in capsys.readouterr().err
