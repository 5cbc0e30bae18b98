"""Normalisation statistics: what the trainer computes and every policy applies."""
import numpy as np
import pytest

from robossm_ros.models.normalization import STD_FLOOR, normalization_from_arrays


def test_a_non_finite_value_names_its_episode():
    proprio, actions = [np.zeros((3, 9)), np.zeros((2, 9))], [np.zeros((3, 7)), np.zeros((2, 7))]
    proprio[1][1, 4] = np.nan
    with pytest.raises(ValueError, match=r"^demos/b: proprio contains NaN or inf"):
        normalization_from_arrays(proprio, actions, sources=["demos/a", "demos/b"])
    with pytest.raises(ValueError, match=r"^normalization: episode 1: proprio contains NaN or inf"):
        normalization_from_arrays(proprio, actions)


def test_std_is_floored_per_axis():
    rng = np.random.default_rng(0)
    actions = rng.normal(size=(50, 7))
    actions[:, 6] = 1.0  # a gripper that never opens
    st = normalization_from_arrays([rng.normal(size=(50, 9))], [actions])
    assert st["actions"]["std"][6] == STD_FLOOR and min(st["actions"]["std"][:6]) > STD_FLOOR
    np.testing.assert_allclose(st["actions"]["mean"], actions.mean(0))
