"""A finite but huge proprio value is refused in the model's dtype before it reaches the state (issue 12)."""
import numpy as np
import pytest
import torch

from robossm_ros.models import ICRTConfig, ICRTPolicy, RoboSSMConfig, RoboSSMPolicy
from robossm_ros.models.finite import NonFiniteError, checked_step, proprio_problem, state_problem

# like a real checkpoint's: the gripper's std is ~0.01, so 1e38 / 0.01 overflows float32
STATS = {"proprio": {"mean": [0.0] * 9, "std": [0.2] * 7 + [0.01, 0.01]},
         "actions": {"mean": [0.0] * 7, "std": [0.3] * 7}}


def _policy(kind):
    torch.manual_seed(0)
    cls, cfg = {"robossm": (RoboSSMPolicy, RoboSSMConfig), "icrt": (ICRTPolicy, ICRTConfig)}[kind]
    p = cls(cfg.from_name("tiny"))
    p.set_normalization(STATS)
    return p


def _obs(p, proprio, seed=0):
    S = p.config.encoder.image_size
    r = np.random.default_rng(seed)
    return {"agentview": r.integers(0, 256, (S, S, 3), dtype=np.uint8),
            "wrist": r.integers(0, 256, (S, S, 3), dtype=np.uint8), "proprio": np.asarray(proprio, float)}


@pytest.mark.parametrize("kind", ["robossm", "icrt"])
@pytest.mark.parametrize("where,value", [(7, 1e38), (2, 1e300), (8, -1e300), (0, float("nan"))])
def test_huge_value_is_refused_and_the_state_kept(kind, where, value):
    p = _policy(kind)
    s0 = p.initial_state()
    ok = np.full(9, 0.01)
    a1, s1 = checked_step(p, _obs(p, ok, 1), s0)
    bad = ok.copy()
    bad[where] = value
    with pytest.raises(NonFiniteError, match="joint_pos|gripper") as exc:
        checked_step(p, _obs(p, bad, 2), s1)
    assert ("gripper" if where >= 7 else "joint_pos") in str(exc.value)
    # what an unchecked step did: the state is poisoned, every later action NaN
    if not np.isnan(value):
        _, poisoned = p.step(_obs(p, bad, 2), s1)
        assert state_problem(poisoned) is not None
    # the state kept: the next valid observation is answered as if the bad one never came
    a_after, _ = checked_step(p, _obs(p, ok, 3), s1)
    a_ref, _ = p.step(_obs(p, ok, 3), s1)
    assert np.all(np.isfinite(a_after))
    np.testing.assert_array_equal(a_after, a_ref)


def test_proprio_problem_names_step_and_dtype():
    p = _policy("robossm")
    rows = np.zeros((5, 9))
    assert proprio_problem(p, rows) is None
    rows[3, 8] = 1e38
    msg = proprio_problem(p, rows)
    assert msg.startswith("step 3: gripper[1] = 1e+38 is not finite in float32")
    assert proprio_problem(p, np.full(9, 1e6)) is None  # large, but survives normalisation


@pytest.mark.parametrize("part, value", [("ssm", float("nan")), ("conv", float("inf")), ("ssm", float("-inf"))])
def test_state_problem_names_the_longhorn_layer(part, value):
    """All layers are checked in one pass; a bad value is still reported with its layer."""
    p = _policy("robossm")
    _, s = p.step(_obs(p, np.zeros(9), 0), p.initial_state())
    assert state_problem(s) is None
    last = len(s.backbone.ssm) - 1
    getattr(s.backbone, part)[last].view(-1)[-1] = value
    assert state_problem(s) == f"the Longhorn state of layer {last} is not finite"
