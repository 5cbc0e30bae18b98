import dataclasses

import numpy as np
import pytest

from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, save_policy

TASK = "pick_up_the_tomato_sauce_and_place_it_in_the_basket"


def _prompts_and_checkpoint(tmp_path, n=3):
    bags = tmp_path / "bags"
    for i in range(n):
        ep = synthetic_episode(steps=8, image_size=64, seed=i, noise=0)
        ep.info = dataclasses.replace(ep.info, suite="libero_object", task=TASK, init_state_index=1000 + i)
        write_episode(bags / "libero_object" / TASK / f"demo_{1000 + i:03d}", ep)
    policy = RoboSSMPolicy(RoboSSMConfig.from_name("tiny", encoder={**RoboSSMConfig.PRESETS["tiny"]["encoder"],
                                                                    "image_size": 64}))
    policy.set_normalization({"proprio": {"mean": np.zeros(9), "std": np.ones(9)},
                              "actions": {"mean": np.zeros(7), "std": np.full(7, 0.3)}})
    return bags, save_policy(policy, tmp_path / "ckpt")


def test_a_rollout_records_the_experts_labels_and_never_serves_as_a_prompt(tmp_path):
    from robossm_ros.eval.dagger import DAGGER_SCENE_BASE, DaggerConfig, plan, run
    from robossm_ros.eval.runner import bags_by_task
    from robossm_ros.sim.demos import attempt_rng
    from robossm_ros.sim.experts import expert_for
    from robossm_ros.sim.libero_env import LiberoEnv

    bags, ckpt = _prompts_and_checkpoint(tmp_path)
    cfg = DaggerConfig(checkpoint=str(ckpt), bags=bags, suite="libero_object", out=tmp_path / "dagger",
                       per_task=1, tasks=[TASK], prompt_demos=2, max_steps=5)
    rows = run(cfg, quiet=True)
    assert len(rows) == 1 and rows[0]["steps"] == 5 and rows[0]["scene"] == DAGGER_SCENE_BASE
    ep = read_episode(rows[0]["bag"])
    assert len(ep) == 5 and ep.object_poses is not None
    record = ep.info.generation["dagger"]
    assert len(record["checkpoint_sha256"]) == 16 and len(record["prompt_bags"]) == 2
    assert record["beta"] == 0.0 and record["executed_expert"] == 0
    assert not ep.info.demonstration
    # the label of the first state is the expert's action there, not the (untrained) policy's
    env = LiberoEnv("libero_object", TASK, cameras=False, max_steps=5)
    try:
        obs = env.reset(DAGGER_SCENE_BASE)
        first = expert_for(env)(env, attempt_rng(0, TASK, DAGGER_SCENE_BASE)).act(obs)
    finally:
        env.close()
    np.testing.assert_allclose(ep.actions[0], first, atol=1e-12)
    assert bags_by_task(tmp_path / "dagger") == {}  # never in an evaluation's prompt pool
    assert plan(cfg) == []  # a rerun resumes: nothing left to do


def test_too_few_prompt_bags_and_bad_settings_are_named(tmp_path):
    from robossm_ros.eval.dagger import DaggerConfig, plan

    bags, ckpt = _prompts_and_checkpoint(tmp_path, n=1)
    cfg = DaggerConfig(checkpoint=str(ckpt), bags=bags, suite="libero_object", out=tmp_path / "d", tasks=[TASK])
    with pytest.raises(ValueError, match="has 1 bag"):
        plan(cfg)
    with pytest.raises(ValueError, match="beta"):
        DaggerConfig(checkpoint=str(ckpt), bags=bags, suite="libero_object", out=tmp_path / "d", beta=1.5)
    with pytest.raises(ValueError, match="not in suite"):
        DaggerConfig(checkpoint=str(ckpt), bags=bags, suite="libero_object", out=tmp_path / "d", tasks=["nope"])


def test_a_freeze_holds_the_arm_while_the_expert_keeps_labelling(tmp_path):
    from robossm_ros.eval.dagger import FREEZE_START, DaggerConfig, run

    bags, ckpt = _prompts_and_checkpoint(tmp_path)
    cfg = DaggerConfig(checkpoint=str(ckpt), bags=bags, suite="libero_object", out=tmp_path / "dagger",
                       per_task=1, tasks=[TASK], prompt_demos=2, max_steps=70, freeze=12)
    (row,) = run(cfg, quiet=True)
    start, stop = row["frozen"]
    assert FREEZE_START[0] <= start <= FREEZE_START[1] and 5 <= stop - start <= 12
    ep = read_episode(row["bag"])
    assert ep.info.generation["dagger"]["frozen"] == [start, stop] and len(ep) == 70
    moved = np.abs(np.diff(ep.joint_pos, axis=0)).sum(axis=1)  # step t -> t+1 is the action of step t
    held, free = moved[start + 1:stop], np.concatenate([moved[1:start], moved[stop + 1:]])
    # the arm slows to a stop (OSC brakes over a few steps), then moves again once the policy has it back
    assert np.all(np.diff(held) < 0) and held[-1] < 0.35 * free.mean(), (held, free)
    assert np.abs(np.diff(ep.actions[start:stop, :3], axis=0)).max() < 0.5  # the labels go on, smoothly
