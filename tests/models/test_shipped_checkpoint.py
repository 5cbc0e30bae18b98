"""The checkpoints shipped in the package run on the shipped demo bags (what the README's main job does).

RoboSSM is the main job's policy; the ICRT baseline is shipped so the README's N_test sweep can be
re-run without training first. Both were trained on libero_object_layouts: the training scenes of
LIBERO-Object (and their layouts), never the scenes of its two test tasks.
"""
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.data.bag_discovery import read_episodes
from robossm_ros.data.policy_io import policy_obs
from robossm_ros.eval.swap import scene_of
from robossm_ros.models.checkpoint import load_policy, pretrained_names, read_checkpoint_info
from robossm_ros.sim import suites

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = {"robossm_libero_object": "robossm", "icrt_libero_object": "icrt"}


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoint_is_a_libero_object_model_that_never_saw_the_test_tasks(name):
    assert set(pretrained_names()) == set(SHIPPED)
    info = read_checkpoint_info(f"pretrained:{name}")
    assert info["model_type"] == SHIPPED[name] and info["config"]["encoder"]["image_size"] == 64
    trained_on = set(info["extra"]["train_tasks"])
    assert trained_on == set(suites.list_tasks("libero_object_layouts", "train"))
    unseen = set(suites.list_tasks("libero_object", "test"))
    assert unseen == set(suites.list_tasks("libero_object_layouts", "test"))
    assert not {scene_of(t) for t in trained_on} & unseen  # neither the tasks nor their scenes
    assert info["extra"]["epoch"] >= 1 and info["extra"]["metrics"]["val_loss"] > 0  # a trained one, traceable
    size = (ROOT / "robossm_ros" / "pretrained" / name / "model.safetensors").stat().st_size
    assert size < 20e6  # small enough for git


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoint_acts_on_a_shipped_prompt(name):
    policy = load_policy(f"pretrained:{name}")
    task = suites.list_tasks("libero_object", "test")[0]
    prompt = read_episodes(ROOT / "bags" / "libero_object" / task, image_size=64)
    state = policy.prefill(prompt)
    ep = prompt[0]
    obs = policy_obs({"agentview": ep.agentview[0], "wrist": ep.wrist[0], "joint_pos": ep.joint_pos[0],
                      "gripper": ep.gripper[0]})
    action, _ = policy.step(obs, state)
    assert action.shape == (7,) and np.all(np.isfinite(action))
