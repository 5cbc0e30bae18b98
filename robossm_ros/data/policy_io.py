"""What a policy exchanges with a robot, in arrays: the observation it is given and the action it may send.

The wire facts of the observation/action contract, beside the topic contract (:mod:`.contract`): the
in-process evaluation, the nodes and the benchmarks all build the policy's input and bound its output
here, so a node serves exactly what an evaluation measured.
"""
from __future__ import annotations

import hashlib

import numpy as np

MODES = ("lockstep", "realtime")
"""How observations and actions are timed: ``lockstep`` (the simulator waits for the action answering each
observation; deterministic) or ``realtime`` (both sides run on their own clocks at the control rate)."""


def policy_obs(obs: dict) -> dict:
    """Simulator observation -> the policy's input dict (no privileged state)."""
    return {"agentview": obs["agentview"], "wrist": obs["wrist"],
            "proprio": np.concatenate([obs["joint_pos"], obs["gripper"]])}


def clip_action(action: np.ndarray) -> np.ndarray:
    """Policies regress actions; the controller accepts [-1, 1] only (as LIBERO's demos are)."""
    return np.clip(np.asarray(action, np.float64), -1.0, 1.0)


class ActionDigest:
    """SHA-256 of the actions a simulator was given, each as it receives it (clipped, float64), so that
    two rollouts (over ROS and in process) can be compared action for action."""

    def __init__(self):
        self._h = hashlib.sha256()

    def update(self, action: np.ndarray) -> None:
        self._h.update(clip_action(action).reshape(-1).tobytes())

    def hexdigest(self) -> str:
        return self._h.hexdigest()
