"""The prompt swap (right vs wrong same-scene prompt), the first-grasp record and the offline
same-scene control: synthetic bags, synthetic privileged state, tiny models."""
import csv
import json

import numpy as np
import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.episode import EpisodeInfo
from robossm_ros.eval import grasp
from robossm_ros.eval import swap as S
from robossm_ros.eval.protocol import Point
from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, save_policy
from robossm_ros.sim.scene_tasks import target_of

KETCHUP = "pick_up_the_ketchup_and_place_it_in_the_basket"
K_MILK = "OBJECT_SCENE_KETCHUP_pick_up_the_milk_and_place_it_in_the_basket"
K_BBQ = "OBJECT_SCENE_KETCHUP_pick_up_the_bbq_sauce_and_place_it_in_the_basket"
MILK = "pick_up_the_milk_and_place_it_in_the_basket"
M_BUTTER = "OBJECT_SCENE_MILK_pick_up_the_butter_and_place_it_in_the_basket"
# the init states each task's demos came from (gaps: the expert failed there)
INITS = {KETCHUP: [0, 1, 2, 3], K_MILK: [0, 1, 3, 5], K_BBQ: [1, 2, 3], MILK: [0, 1, 2], M_BUTTER: [0, 2, 7]}
SUITE_ORDER = [KETCHUP, K_BBQ, K_MILK, MILK, M_BUTTER]


def _write_bags(root, inits=INITS, steps=3, size=16):
    for k, (task, idx) in enumerate(inits.items()):
        for i in idx:
            ep = synthetic_episode(steps=steps + i % 2, image_size=size, seed=100 * k + i, noise=0)
            ep.info = EpisodeInfo(suite="libero_object_ambiguous", task=task, init_state_index=i)
            write_episode(root / task / f"demo_{i:03d}", ep)
    return root


# ------------------------------------------------------------------------------------ grasp record

OBJECTS = {"ketchup_1": {"pos": np.array([0.10, 0.00, 0.05])}, "milk_1": {"pos": np.array([-0.10, 0.05, 0.06])},
           "basket_1": {"pos": np.array([0.0, 0.27, 0.0])}}
GOAL = [("in", "milk_1", "basket_1_contain_region")]


def test_grasp_classifier_on_synthetic_privileged_state():
    target, containers = grasp.goal_objects(GOAL, list(OBJECTS))
    assert target == "milk_1" and containers == {"basket_1"}
    near_target = grasp.classify([-0.11, 0.06, 0.20], OBJECTS, target, containers)
    assert near_target["class"] == "near_target" and near_target["nearest"] == "milk_1"
    assert near_target["nearest_xy_m"] == pytest.approx(np.hypot(0.01, 0.01), abs=1e-4)
    assert near_target["nearest_dz_m"] == pytest.approx(0.14) and near_target["target"] == "milk_1"
    other = grasp.classify([0.12, 0.01, 0.1], OBJECTS, target, containers)
    assert other["class"] == "near_other" and other["nearest"] == "ketchup_1"
    assert other["target_xy_m"] == pytest.approx(np.hypot(0.22, 0.04), abs=1e-4)
    # only xy counts; nothing within 5 cm is "elsewhere", even right above the basket (not a candidate)
    assert grasp.classify([0.0, 0.27, 0.5], OBJECTS, target, containers)["class"] == "elsewhere"
    assert grasp.classify([0.0, 0.27, 0.5], OBJECTS, target, ())["class"] == "near_other"  # basket counted
    assert grasp.classify([0.0, 0.0, 0.0], {}, target)["class"] == "elsewhere"

    class Raw:
        objects_dict = dict.fromkeys(OBJECTS)
        fixtures_dict = {"main_table": None}

    class Env:
        raw = Raw()

        def goal_predicates(self):
            return GOAL

    rec = grasp.GraspRecorder(Env())
    assert rec.exclude == {"basket_1", "main_table"}
    assert rec.result() == {"class": "never_closed", "target": "milk_1"}
    obs = {"privileged": {"eef_pos": np.array([0.105, 0.0, 0.1]), "objects": OBJECTS}}
    far = {"privileged": {"eef_pos": np.array([-0.1, 0.05, 0.1]), "objects": OBJECTS}}
    rec.observe(1, far, np.array([0, 0, 0, 0, 0, 0, -1.0]))  # open: only the approach is tracked
    hover = grasp.GraspRecorder(Env())
    above = {"privileged": {"eef_pos": np.array([-0.09, 0.05, 0.3]), "objects": OBJECTS}}  # over the milk
    for step, o in enumerate((obs, above, obs), 1):
        hover.observe(step, o, np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert hover.result() == {"class": "never_closed", "target": "milk_1", "closest_xy_m": 0.01,
                              "closest_dz_m": 0.24, "closest_step": 2, "closest_other": "ketchup_1",
                              "closest_other_xy_m": 0.005, "closest_other_dz_m": 0.05}
    rec.observe(2, obs, np.array([0, 0, 0, 0, 0, 0, 0.7]))  # the first close
    rec.observe(3, far, np.array([0, 0, 0, 0, 0, 0, 1.0]))  # later closes do not overwrite it
    got = rec.result()
    assert got["class"] == "near_other" and got["step"] == 2 and got["nearest"] == "ketchup_1"
    assert grasp.GraspRecorder(object()).result() is None  # a test double without LIBERO's goal


def test_grasp_tally_per_label_and_prompt_size_failed_and_all(tmp_path):
    def row(model, cls, success, nearest=None, prompt_target=None):
        g = {"class": cls, "target": "milk_1", "nearest": nearest}
        return {"model": model, "prompt_demos": 2, "success": success, "grasp": g, "prompt_target": prompt_target}

    rows = [row("m_right", "near_target", True, "milk_1", "milk_1"), row("m_right", "elsewhere", False),
            row("m_wrong", "near_other", False, "ketchup_1", "ketchup_1"),
            row("m_wrong", "near_other", False, "bbq_sauce_1", "ketchup_1"),
            row("m_wrong", "never_closed", False), {"model": "m_wrong", "prompt_demos": 2, "success": False}]
    table = grasp.write_tally(rows, tmp_path / "grasp.csv")
    by = {(t["label"], t["episodes"]): t for t in table}
    assert by[("m_right", "all")]["n"] == 2 and by[("m_right", "all")]["near_target"] == 1
    assert by[("m_right", "failed")]["n"] == 1 and by[("m_right", "failed")]["elsewhere"] == 1
    wrong = by[("m_wrong", "failed")]
    assert (wrong["n"], wrong["near_other"], wrong["never_closed"], wrong["no_record"]) == (4, 2, 1, 1)
    assert wrong["near_prompt_target"] == 1  # went for the object the (wrong) prompt showed
    assert by[("m_right", "all")]["near_prompt_target"] == 0  # the right prompt's object is the target
    saved = list(csv.DictReader(open(tmp_path / "grasp.csv")))
    assert len(saved) == 4 and list(saved[0])[:4] == ["label", "prompt_demos", "episodes", "n"]


# ------------------------------------------------------------------------------------ prompt swap

def test_swap_pairs_stay_in_their_scene():
    assert S.scene_of(K_MILK) == KETCHUP and S.scene_of(KETCHUP) == KETCHUP
    # a layout is a scene of its own, shared by the tasks of that layout only
    k2_milk, k2 = (K_MILK.replace("KETCHUP_", "KETCHUP_LAYOUT2_"),
                   "OBJECT_SCENE_KETCHUP_LAYOUT2_pick_up_the_ketchup_and_place_it_in_the_basket")
    assert S.scene_of(k2_milk) == k2 and S.scene_of(k2) == k2 and S.scene_of(k2) != S.scene_of(
        K_MILK.replace("KETCHUP_", "KETCHUP_LAYOUT3_"))
    assert target_of(K_MILK) == "milk_1" and target_of(KETCHUP) == "ketchup_1"
    assert S.per_scene(SUITE_ORDER, 2) == [KETCHUP, K_BBQ, MILK, M_BUTTER]
    # two evaluated tasks of a scene: a mutual pair; all of a scene: cyclic; alone: the scene's next task
    assert S.swap_pairs([KETCHUP, K_BBQ, MILK, M_BUTTER], SUITE_ORDER) == [
        (KETCHUP, K_BBQ), (K_BBQ, KETCHUP), (MILK, M_BUTTER), (M_BUTTER, MILK)]
    assert S.swap_pairs(SUITE_ORDER[:3], SUITE_ORDER) == [(KETCHUP, K_BBQ), (K_BBQ, K_MILK), (K_MILK, KETCHUP)]
    assert S.swap_pairs([K_MILK, MILK], SUITE_ORDER) == [(K_MILK, KETCHUP), (MILK, M_BUTTER)]
    with pytest.raises(ValueError, match="no other task of its scene"):
        S.swap_pairs([MILK], [MILK, KETCHUP])
    assert S.parse_ranges("40-42,45") == [40, 41, 42, 45]
    with pytest.raises(ValueError, match="goes down"):
        S.parse_ranges("9-3")


def test_prompt_swap_jobs_pair_same_scene_prompts_and_avoid_training_init_states(tmp_path):
    from robossm_ros.eval.runner import bags_by_task

    root = _write_bags(tmp_path / "bags")
    index = bags_by_task(root)
    pairs = S.swap_pairs(SUITE_ORDER, SUITE_ORDER)
    points = S.swap_points([("m", "ck")], "libero_object_ambiguous", pairs, [2], seeds=(0, 1))
    assert len(points) == 2 * len(SUITE_ORDER) * 2
    used = {KETCHUP: {0, 1, 2, 3, 5}, MILK: {0, 1, 2, 7}}  # per scene: every task's demos
    for init_range in (None, S.parse_ranges("3-12")):
        plan = S.plan_swap(points, index, episodes=4, init_range=init_range, n_init_states=lambda s, t: 50)
        assert len(plan) == 4 * len(points)
        by_point: dict = {}
        for point, e, init, prompt in plan:
            scene = S.scene_of(point.task)
            assert init not in used[scene]  # never a scene a training demo of ANY task of the scene started from
            if init_range is None:
                assert init > max(used[scene])
            else:
                assert init in init_range
            which = point.model.rsplit("_", 1)[1]
            assert (which == "right") == (point.prompt_task == point.task)
            assert S.scene_of(point.prompt_task) == scene  # the wrong prompt is of the same scene
            assert all(p.split("/")[-2] == point.prompt_task for p in prompt) and len(prompt) == 2
            by_point.setdefault((point.task, point.seed), {}).setdefault(which, []).append((e, init, prompt))
        for (task, seed), both in by_point.items():
            right, wrong = sorted(both["right"]), sorted(both["wrong"])
            assert [i for _, i, _ in right] == [i for _, i, _ in wrong]  # the same scenes for both prompts
            r_inits = [index[task][1][next(b for b in index[task][0] if str(b) == p)] for p in right[0][2]]
            partner = dict(pairs)[task]
            w_inits = [index[partner][1][next(b for b in index[partner][0] if str(b) == p)] for p in wrong[0][2]]
            assert r_inits == w_inits  # both prompts from the same init states where the tasks share enough
    with pytest.raises(ValueError, match="episodes requested"):
        S.plan_swap(points, index, episodes=5, init_range=S.parse_ranges("0-8"), n_init_states=lambda s, t: 50)
    bad = [Point("m_wrong", "ck", "libero_object_ambiguous", KETCHUP, 2, prompt_task=MILK)]
    with pytest.raises(ValueError, match="a task of another scene"):
        S.plan_swap(bad, index, episodes=1, n_init_states=lambda s, t: 50)


def test_points_without_a_prompt_task_keep_their_keys():
    p = Point("m", "c", "libero_object", KETCHUP, 2)
    assert "prompt_task" not in json.loads(p.key())  # old results files still resume
    assert json.loads(Point("m", "c", "libero_object", KETCHUP, 2, prompt_task=K_MILK).key())["prompt_task"] == K_MILK


@pytest.mark.sim
def test_prompt_swap_preset_in_libero(tmp_path):
    """One task, one episode with the right and one with the wrong prompt (the scene's next task in
    the suite, bbq sauce), 3 steps."""
    from robossm_ros.cli import main

    root = _write_bags(tmp_path / "bags", {KETCHUP: [0, 1], K_BBQ: [0, 1, 2], K_MILK: [5]}, steps=3, size=32)
    policy = RoboSSMPolicy(RoboSSMConfig.from_name("tiny", encoder={**RoboSSMConfig.PRESETS["tiny"]["encoder"],
                                                                    "image_size": 32}))
    ckpt = save_policy(policy, tmp_path / "ck")
    out = tmp_path / "swap"
    rc = main(["eval", "--preset", "libero_object_prompt_swap", "--checkpoint", f"m={ckpt}", "--bags", str(root),
               "--tasks", KETCHUP, "--episodes", "1", "--max-steps", "3", "--init-states", "1-6",
               "--out", str(out)])
    assert rc == 0
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["model"], r["task"], r["prompt_task"]) for r in rows) == [
        ("m_right", KETCHUP, KETCHUP), ("m_wrong", KETCHUP, K_BBQ)]
    assert rows[0]["init_state"] == rows[1]["init_state"]  # the same scene for both prompts
    for r in rows:
        assert r["init_state"] in (3, 4, 6) and r["steps"] == 3 and r["prompt"] in ("right", "wrong")
        assert r["prompt_inits"] == [0, 1] and r["grasp"]["target"] == target_of(r["task"])
        assert r["grasp"]["class"] in grasp.CLASSES
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert list(summary[0]) == ["label", "prompt_demos", "seeds", "episodes", "rate_mean", "rate_std", "per_seed"]
    assert {s["label"] for s in summary} == {"m_right", "m_wrong"}
    assert (out / "grasp.csv").is_file()
    (out / "grasp.csv").unlink()
    assert main(["eval", "--grasp-report", str(out)]) == 0 and (out / "grasp.csv").is_file()


# ------------------------------------------------------------------------------------ offline

def test_offline_same_scene_control_on_held_out_queries(tmp_path):
    from robossm_ros.cli import main

    inits = {KETCHUP: [0, 1, 2, 3, 4], K_MILK: [0, 1, 2, 3, 4], MILK: [0, 1, 2]}  # the milk scene has one task
    root = _write_bags(tmp_path / "bags", inits, steps=4, size=32)
    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    out = tmp_path / "off"
    rc = main(["eval", "--offline", "--other-prompt", "scene", "--checkpoint", f"m={ckpt}", "--bags", str(root),
               "--suite", "libero_object_ambiguous", "--prompt-demos", "1,2", "--queries", "2",
               "--query-init-states", "3-4", "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader(open(out / "queries.csv")))
    assert len(rows) == 2 * 2 * 2 * 2  # tasks (the lone milk task left out) x queries x N x {same, other}
    assert {r["task"]: r["other_task"] for r in rows} == {KETCHUP: K_MILK, K_MILK: KETCHUP}
    for r in rows:
        assert r["query_init"] in ("3", "4")  # held-out queries only
        assert r["query_init"] not in r["prompt_inits"].split()
    for key in {(r["task"], r["query_bag"], r["prompt_demos"]) for r in rows}:
        same, other = ([r for r in rows if (r["task"], r["query_bag"], r["prompt_demos"]) == key
                        and r["prompt_task"] == pt] for pt in ("same", "other"))
        assert same[0]["prompt_inits"] == other[0]["prompt_inits"]  # the same scenes, another target
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert len(summary) == 4 and all(s["queries"] == "4" for s in summary)
    assert all(s["gain_vs_other"] != "" for s in summary if s["prompt_task"] == "same")
    assert json.loads((out / "config.json").read_text())["tasks"] == [KETCHUP, K_MILK]
    # errors name the problem: too few held-out queries; a task alone in its scene when named
    assert main(["eval", "--offline", "--other-prompt", "scene", "--checkpoint", f"m={ckpt}", "--bags", str(root),
                 "--tasks", KETCHUP, K_MILK, "--queries", "3", "--query-init-states", "3-4",
                 "--out", str(out / "x")]) == 1
    assert main(["eval", "--offline", "--other-prompt", "scene", "--checkpoint", f"m={ckpt}", "--bags", str(root),
                 "--tasks", KETCHUP, MILK, "--queries", "1", "--out", str(out / "y")]) == 1


def test_prompt_swap_cli_errors_are_one_line(tmp_path, capsys):
    from robossm_ros.cli import main

    root = _write_bags(tmp_path / "bags", {KETCHUP: [0, 1]})
    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    base = ["eval", "--checkpoint", f"m={ckpt}", "--bags", str(root), "--out", str(tmp_path / "o")]
    # the wrong prompt's task (the scene's next one, bbq sauce) has no training bags
    assert main(base + ["--preset", "libero_object_prompt_swap", "--tasks", KETCHUP]) == 1
    err = capsys.readouterr().err
    assert f"task {K_BBQ!r}: 0 demonstration bags available" in err and len(err.strip().splitlines()) == 1
    assert main(base + ["--tasks", KETCHUP, "--init-states", "40-49"]) == 1
    assert "belong to the prompt swap" in capsys.readouterr().err


def test_prompt_averaging_scales_only_long_prompts_and_keeps_old_keys():
    from robossm_ros.models.conditioning import averaged_prefill_gamma

    assert averaged_prefill_gamma(1.0, 32, 2) == 1 / 16 and averaged_prefill_gamma(0.5, 8, 2) == 0.125
    assert averaged_prefill_gamma(1.0, 2, 2) == 1.0 and averaged_prefill_gamma(0.75, 1, 2) == 0.75  # <= N_train
    p = Point("m", "c", "libero_object", KETCHUP, 16, gamma=0.5)
    assert "prefill_gamma" not in json.loads(p.key()) and p.prompt_gamma == 0.5  # old results files still resume
    q = Point("m", "c", "libero_object", KETCHUP, 16, gamma=0.5, prefill_gamma=0.0625)
    assert json.loads(q.key())["prefill_gamma"] == 0.0625 and q.prompt_gamma == 0.0625 and q.key() != p.key()
