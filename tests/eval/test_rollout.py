"""The action digest: one definition of how an applied action is hashed, shared by the bridge's stepper and the
in-process side of the over-ROS comparison."""
import hashlib

import numpy as np

from robossm_ros.data.policy_io import ActionDigest, clip_action
from robossm_ros.nodes.rollout import EpisodeRunner
from robossm_ros.ros.eval_over_ros import _ActionDigest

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
