"""In-process rollouts: a prefilled policy against the LIBERO simulator, one episode at a time.

The policy sees only the canonical observation (two upright RGB cameras + 9-D proprio); privileged
simulator state never reaches it. ``run_episode`` is the single definition of an evaluation
episode: the ROS evaluation (sim_bridge_node + policy_node in lockstep) must reproduce it exactly.
"""
from __future__ import annotations

import time

import numpy as np

from robossm_ros.data.policy_io import clip_action, policy_obs
from robossm_ros.eval.grasp import GraspRecorder
from robossm_ros.sim.suites import episode_score


def run_episode(env, policy, prompt_state, init_state_index: int, gamma: float = 1.0,
                partial_credit: bool = False, frames: list | None = None, trace: list | None = None) -> dict:
    """Roll out one episode from a LIBERO init state.

    Args:
        env: a LiberoEnv with cameras (its ``max_steps`` bounds the episode).
        policy: a policy with ``step(obs, state, gamma=...)``.
        prompt_state: the prefilled prompt state; it is cloned, never advanced.
        init_state_index: which LIBERO init state to start from.
        gamma: test-time beta-scaling factor.
        partial_credit: score = fraction of goal predicates that hold at the end (LIBERO-Long: 0.5
            per object placed) instead of 0/1 (:func:`robossm_ros.sim.suites.episode_score`).
        frames: if a list, agentview frames are appended to it (for videos).
        trace: if a list, every policy input (see :func:`policy_obs`) is appended to it (latent plots).

    Returns:
        {"init_state": i, "success": bool, "steps": int, "score": float, "wall_s": float, "grasp": dict}
        where ``grasp`` says where the gripper was first commanded to close and which object was
        nearest (:mod:`robossm_ros.eval.grasp`, from privileged state the policy never sees; absent
        for an env without LIBERO's goal).
    """
    t0 = time.perf_counter()
    state = prompt_state.clone()
    obs = env.reset(init_state_index)
    grasp = GraspRecorder(env)
    success, steps = False, 0
    if frames is not None:
        frames.append(obs["agentview"])
    for steps in range(1, env.max_steps + 1):
        inp = policy_obs(obs)
        if trace is not None:
            trace.append(inp)
        action, state = policy.step(inp, state, gamma=gamma)
        action = clip_action(action)
        grasp.observe(steps, obs, action)
        obs, done, success = env.step(action)
        if frames is not None:
            frames.append(obs["agentview"])
        if done:
            break
    progress = env.goal_progress() if partial_credit else []  # privileged state: read only to score
    out = {"init_state": int(init_state_index), "success": bool(success), "steps": int(steps),
           "score": episode_score(progress, partial_credit, success=success),
           "wall_s": round(time.perf_counter() - t0, 2)}
    if (g := grasp.result()) is not None:
        out["grasp"] = g
    return out
