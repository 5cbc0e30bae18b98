"""In-process rollouts: a prefilled policy against the LIBERO simulator, one episode at a time.

The policy sees only the canonical observation (two upright RGB cameras + 9-D proprio); privileged
simulator state never reaches it. ``run_episode`` asks the policy for each action and applies it through
:class:`robossm_ros.sim.episode_runner.EpisodeRunner`, the episode the sim bridge steps too, so the ROS
evaluation (sim_bridge_node + policy_node in lockstep) reproduces it exactly.
"""
from __future__ import annotations

import time

from robossm_ros.data.policy_io import clip_action, policy_obs
from robossm_ros.eval.grasp import GraspRecorder
from robossm_ros.sim.episode_runner import EpisodeRunner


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
    runner = EpisodeRunner(env, partial_credit=partial_credit)
    obs = runner.start(init_state_index)
    grasp = GraspRecorder(env)
    if frames is not None:
        frames.append(obs["agentview"])
    while runner.active:
        inp = policy_obs(obs)
        if trace is not None:
            trace.append(inp)
        action, state = policy.step(inp, state, gamma=gamma)
        action = clip_action(action)  # as the runner applies it: what the grasp record must see
        grasp.observe(runner.steps + 1, obs, action)
        obs, _ = runner.step(action)
        if frames is not None:
            frames.append(obs["agentview"])
    record = runner.outcome()
    out = {key: record[key] for key in ("init_state", "success", "steps", "score")}
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    if (g := grasp.result()) is not None:
        out["grasp"] = g
    return out
