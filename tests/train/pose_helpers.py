"""Synthetic object poses for the bags of tests that read /object_poses."""
import numpy as np

from robossm_ros.data.episode import ObjectPoses

SCENES = {0: ("basket_1", "milk_1", "butter_1"), 1: ("basket_1", "ketchup_1", "milk_1")}


def _poses(names, steps, seed):
    rng = np.random.default_rng(seed)
    p = np.zeros((steps, len(names), 7))
    p[:, :, :3] = rng.uniform(-0.3, 0.3, (1, len(names), 3)) + np.linspace(0, 0.05, steps)[:, None, None]
    p[:, :, 6] = 1.0
    return ObjectPoses(names, p)
