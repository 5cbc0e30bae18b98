"""One episode for both evaluations: the action digest, hashed one way by the bridge's runner and the in-process
side of the over-ROS comparison, and run_episode stepping that same runner."""
import hashlib

import numpy as np

from robossm_ros.data.policy_io import ActionDigest, clip_action
from robossm_ros.eval.rollout import run_episode
from robossm_ros.ros.eval_over_ros import _ActionDigest
from robossm_ros.sim.episode_runner import EpisodeRunner

ACTIONS = [np.array([0.5, -2.0, 0.1, 3.0, -0.3, 0.0, 1.0]),
           np.array([9.0, 0.2, -0.2, 0.0, 0.1, -9.0, -1.0], np.float32)]


class _Env:
    task_name, max_steps = "a_task", 10

    def reset(self, i):
        return {"step": 0}

    def step(self, action):
        assert action.dtype == np.float64 and np.all(np.abs(action) <= 1)  # clipped before the simulator
        return {}, False, False

    def goal_progress(self):
        return []


class _Policy:
    def __init__(self):
        self.actions = list(ACTIONS)

    def step(self, obs, state, **kwargs):
        return self.actions.pop(0), state


def test_every_rollout_hashes_the_actions_as_the_simulator_receives_them():
    expected = hashlib.sha256(b"".join(np.clip(np.asarray(a, np.float64), -1, 1).tobytes() for a in ACTIONS))
    digest = ActionDigest()
    for a in ACTIONS:
        digest.update(a)
    assert digest.hexdigest() == expected.hexdigest()

    runner = EpisodeRunner(_Env(), "libero_object")  # the bridge, one action per message
    runner.start(0)
    for a in ACTIONS:
        runner.step(a)
    assert runner.outcome()["actions_sha256"] == expected.hexdigest()

    wrapped = _ActionDigest(_Policy())  # the in-process side of --compare-in-process
    for _ in ACTIONS:
        wrapped.step({}, None)
    assert wrapped.hexdigest() == expected.hexdigest()
    assert np.array_equal(clip_action(ACTIONS[1]), np.clip(ACTIONS[1].astype(np.float64), -1, 1))


class _CameraEnv(_Env):
    """Observations with the policy's inputs; never succeeds, so only max_steps ends an episode."""

    def reset(self, i):
        return {"agentview": np.zeros((2, 2, 3), np.uint8), "wrist": np.zeros((2, 2, 3), np.uint8),
                "joint_pos": np.zeros(7), "gripper": np.zeros(2)}

    def step(self, action):
        super().step(action)
        return self.reset(0), False, False


class _State:
    def clone(self):
        return self


def test_the_in_process_episode_is_the_episode_the_bridge_steps():
    """run_episode applies its policy's actions through the bridge's EpisodeRunner: the same bound
    (max_steps, though the env never says done) and the same record."""
    policy = _Policy()
    policy.actions = [ACTIONS[k % 2] for k in range(_CameraEnv.max_steps)]
    actions = list(policy.actions)
    out = run_episode(_CameraEnv(), policy, _State(), 3)
    runner = EpisodeRunner(_CameraEnv(), "libero_object")
    runner.start(3)
    done = [runner.step(a)[1] for a in actions]
    record = runner.outcome()
    assert done == [False] * (len(actions) - 1) + [True] and not runner.active
    assert {k: out[k] for k in ("init_state", "success", "steps", "score")} == \
        {k: record[k] for k in ("init_state", "success", "steps", "score")} == \
        {"init_state": 3, "success": False, "steps": _CameraEnv.max_steps, "score": 0.0}
