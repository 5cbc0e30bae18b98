"""Evaluation over ROS in lockstep reproduces the in-process evaluation, episode for episode.

Real processes (the installed sim_bridge_node and policy_node, DDS on loopback), real LIBERO, a real
(tiny, random-weight) checkpoint and real demo bags; compared with robossm_ros.eval.rollout.run_episode
on the same checkpoint, prompt and init states, down to a hash of every applied action.
"""
from __future__ import annotations

import pytest

from robossm_ros.ros.eval_over_ros import OverRosConfig, compare, run_in_process, run_over_ros

from tests.nodes.conftest import TINY_IMAGE

pytestmark = [pytest.mark.ros, pytest.mark.sim]


def test_lockstep_over_ros_equals_in_process(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    cfg = OverRosConfig(checkpoint=str(tiny_checkpoint), prompt_bags=[str(p) for p in prompt_bags],
                        episodes=2, init_state=0, max_steps=6, image_size=TINY_IMAGE, mode="lockstep",
                        install=str(ros_install), log_dir=str(tmp_path / "logs"))
    ros = run_over_ros(cfg, progress=lambda m: None)
    local = run_in_process(cfg, progress=lambda m: None)
    assert [e["init_state"] for e in ros["episodes"]] == [0, 1]
    assert all(e["steps"] == 6 and e["reason"] == "max_steps" for e in ros["episodes"])  # random weights
    assert compare(ros, local) == []
    # the two episodes start from different init states: their actions differ, so the hash is a real check
    assert ros["episodes"][0]["actions_sha256"] != ros["episodes"][1]["actions_sha256"]
    assert ros["success_rate"] == local["success_rate"]


def test_default_init_states_skip_the_prompt_scenes():
    """Without --init-state the episodes start where no prompt bag was recorded."""
    from pathlib import Path

    from robossm_ros.ros.eval_over_ros import resolve_init_states, resolve_prompt

    root = Path(__file__).resolve().parents[2] / "bags" / "libero_object"
    task = root / "pick_up_the_cream_cheese_and_place_it_in_the_basket"
    cfg = OverRosConfig(checkpoint="unused", prompt_bags=[str(task / "demo_001"), str(task / "demo_003")],
                        episodes=3)
    assert resolve_init_states(cfg, resolve_prompt(cfg)) == [0, 2, 4]
    cfg = OverRosConfig(checkpoint="unused", prompt_bags=[str(task)], episodes=2)
    assert resolve_init_states(cfg, resolve_prompt(cfg)) == [4, 5]
    cfg = OverRosConfig(checkpoint="unused", prompt_bags=[str(task)], episodes=2, init_state=1)
    assert resolve_init_states(cfg, resolve_prompt(cfg)) == [1, 2]  # explicit: as asked
    with pytest.raises(ValueError, match="init_state"):
        OverRosConfig(checkpoint="unused", prompt_bags=[str(task)], init_state=-2)


def test_a_refused_configure_is_reported_with_its_reason(ros_install, tiny_checkpoint, tmp_path):
    """policy_node runs managed under eval --over-ros: a prompt bag of another image size (the "mismatched
    cameras" case) fails its configure transition, and the evaluation stops leading with the reason the
    node logged, not a traceback or a timeout."""
    from robossm_ros.data.bag_write import write_episode
    from robossm_ros.data.cli import synthetic_episode

    bag = write_episode(tmp_path / "bag48", synthetic_episode(steps=5, image_size=48, seed=3))
    cfg = OverRosConfig(checkpoint=str(tiny_checkpoint), prompt_bags=[str(bag)], episodes=1, init_state=0,
                        max_steps=2, mode="lockstep", install=str(ros_install), log_dir=str(tmp_path / "logs"),
                        startup_timeout_s=120)
    with pytest.raises(RuntimeError, match=r"^policy_node failed to configure: .*bag48.*48x48") as err:
        run_over_ros(cfg, progress=lambda m: None)
    assert "Traceback" not in str(err.value)
