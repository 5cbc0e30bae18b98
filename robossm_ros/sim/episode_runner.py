"""One LIBERO evaluation episode, one action at a time: the single definition both evaluations step.

The in-process evaluation (:func:`robossm_ros.eval.rollout.run_episode`) asks its policy for each action
in a loop; the sim bridge (``sim_bridge_node``) gets its actions one by one from a topic. Both drive this
runner, so an episode over ROS in lockstep is the in-process episode, down to the action hash:

- ``start(i)``: ``env.reset(i)`` (settle steps included), step 0's observation;
- ``step(a)``: the action is clipped to [-1, 1] (``clip_action``: policies regress actions), then one
  simulator step; the episode ends on LIBERO's success or after ``env.max_steps`` steps;
- ``outcome()``: success, steps taken, score (``robossm_ros.sim.suites.episode_score``: the fraction of
  goal predicates for partial-credit suites, else success) and the SHA-256 of the applied actions
  (``robossm_ros.data.policy_io.ActionDigest``), so two rollouts can be compared action for action.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from robossm_ros.data.policy_io import ActionDigest, clip_action
from robossm_ros.sim.suites import episode_score, uses_partial_credit


class EpisodeRunner:
    """Steps one episode at a time on a LiberoEnv and reports its outcome.

    Args:
        env: a :class:`robossm_ros.sim.libero_env.LiberoEnv` (cameras on), or anything with its ``reset``,
            ``step``, ``goal_progress``, ``task_name`` and ``max_steps``.
        suite: its suite name, for the outcome record (and partial credit when ``partial_credit`` is None).
        partial_credit: score by the fraction of goal predicates met; None: as the suite does.
    """

    def __init__(self, env, suite: str = "", partial_credit: bool | None = None):
        self.env = env
        self.suite = suite
        self.partial_credit = uses_partial_credit(suite) if partial_credit is None else bool(partial_credit)
        self.episode = -1
        self.init_state = -1
        self.active = False
        self.steps = 0
        self.success = False
        self._digest = ActionDigest()
        self._t0 = time.monotonic()

    def start(self, init_state: int) -> dict:
        """Reset to LIBERO init state ``init_state``; return the first observation."""
        obs = self.env.reset(int(init_state))
        self.episode += 1
        self.init_state = int(init_state)
        self.steps = 0
        self.success = False
        self._digest = ActionDigest()
        self._t0 = time.monotonic()
        self.active = self.env.max_steps > 0
        return obs

    def step(self, action: np.ndarray) -> tuple[dict, bool]:
        """Apply one action (clipped to [-1, 1]); return (observation, episode over).

        Raises:
            ValueError: the action is not 7 finite values (from LiberoEnv).
            RuntimeError: no episode is running.
        """
        if not self.active:
            raise RuntimeError("no episode is running: call start(init_state) first")
        action = clip_action(action)
        obs, done, success = self.env.step(action)  # rejects non-finite / wrong-shape actions
        self._digest.update(action)
        self.steps += 1
        self.success = bool(success)
        done = bool(done) or self.steps >= self.env.max_steps
        if done:
            self.active = False
        return obs, done

    def outcome(self, reason: str | None = None) -> dict[str, Any]:
        """The episode record (ends the episode if it is still running)."""
        self.active = False
        progress = self.env.goal_progress() if self.partial_credit else []  # privileged state: read only to score
        score = episode_score(progress, self.partial_credit, success=self.success)
        if reason is None:
            reason = "success" if self.success else "max_steps"
        return {
            "episode": self.episode, "suite": self.suite, "task": self.env.task_name,
            "init_state": self.init_state, "success": self.success, "score": score,
            "steps": self.steps, "max_steps": self.env.max_steps, "reason": reason,
            "wall_s": round(time.monotonic() - self._t0, 3), "actions_sha256": self._digest.hexdigest(),
        }
