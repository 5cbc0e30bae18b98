"""`robossm eval --offline`: the prompted action error on recorded demos, with the other-task control."""
import csv

import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.episode import EpisodeInfo
from robossm_ros.eval.offline import draw, offline_sweep
from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, save_policy

TASKS = ["pick_up_the_tomato_sauce_and_place_it_in_the_basket", "pick_up_the_cream_cheese_and_place_it_in_the_basket"]


@pytest.fixture
def pool(tmp_path):
    root = tmp_path / "bags"
    for t, task in enumerate(TASKS):
        for i in range(4):
            ep = synthetic_episode(steps=6 + i, image_size=32, seed=10 * t + i)
            ep.info = EpisodeInfo(suite="libero_object", task=task, init_state_index=1000 + i)
            write_episode(root / task / f"demo_{i:03d}", ep)
    return root


def test_offline_sweep_scores_every_query_after_same_and_other_task_prompts(pool, tmp_path):
    from robossm_ros.cli import main

    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    out = tmp_path / "out"
    rc = main(["eval", "--offline", "--checkpoint", f"m={ckpt}", "--bags", str(pool), "--tasks", *TASKS,
               "--prompt-demos", "1,3", "--queries", "2", "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "queries.csv")))
    assert len(rows) == 2 * 2 * 2 * 2  # tasks x queries x N x {same, other}
    assert {(r["prompt_task"], r["prompt_demos"]) for r in rows} == {(pt, n) for pt in ("same", "other")
                                                                     for n in ("1", "3")}
    assert all(float(r["l1"]) > 0 for r in rows)
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert len(summary) == 4 and all(s["queries"] == "4" for s in summary)
    for s in summary:  # the paired gain of the same-task prompt, on the same queries
        same = [float(r["l1"]) for r in rows if r["prompt_task"] == "same" and r["prompt_demos"] == s["prompt_demos"]]
        other = [float(r["l1"]) for r in rows if r["prompt_task"] == "other" and r["prompt_demos"] == s["prompt_demos"]]
        if s["prompt_task"] == "same":
            assert float(s["gain_vs_other"]) == pytest.approx(sum(other) / 4 - sum(same) / 4, abs=1e-4)
        else:
            assert s["gain_vs_other"] == ""
    assert (out / "plot.png").stat().st_size > 0 and (out / "config.json").is_file()
    (out / "summary.csv").unlink()
    assert main(["eval", "--offline", "--report", str(out)]) == 0 and (out / "summary.csv").is_file()
    again = offline_sweep([("m", str(ckpt))], pool, TASKS, [1, 3], 2, quiet=True)  # seeded: reproducible
    assert [r["l1"] for r in again] == [float(r["l1"]) for r in rows]


def test_a_query_is_never_in_its_own_prompt(pool):
    bags = sorted((pool / TASKS[0]).iterdir())
    for q in bags:
        for n in (1, 2, 3):
            drawn = draw(bags, n, q, TASKS[0], 0, "offline", q.name, n)
            assert len(drawn) == n and q not in drawn
    with pytest.raises(ValueError, match="3 bags available besides the query, prompt_demos=4"):
        draw(bags, 4, bags[0], TASKS[0], 0)


def test_offline_errors_name_the_problem(pool, tmp_path, capsys):
    from robossm_ros.cli import main

    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    base = ["eval", "--offline", "--checkpoint", f"m={ckpt}", "--bags", str(pool), "--out", str(tmp_path / "o")]
    assert main(base + ["--tasks", TASKS[0]]) == 1
    assert "needs at least two tasks" in capsys.readouterr().err
    assert main(base + ["--tasks", *TASKS, "--queries", "5"]) == 1
    assert "4 demonstration bags under" in capsys.readouterr().err
