import dataclasses

import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode

from tests.train.pose_helpers import SCENES, _poses


@pytest.fixture(scope="session")
def demo_bags(tmp_path_factory):
    """3 tasks x 4 synthetic demos (16-25 steps, 32 px) as real bags, laid out <task>/demo_XXX."""
    root = tmp_path_factory.mktemp("bags")
    for t in range(3):
        for d in range(4):
            ep = synthetic_episode(steps=16 + 3 * d, image_size=32, seed=10 * t + d, noise=0)
            ep.info = dataclasses.replace(ep.info, suite="synthetic", task=f"task_{t}",
                                          language=f"do thing {t}", init_state_index=d)
            write_episode(root / f"task_{t}" / f"demo_{d:03d}", ep)
    return root


@pytest.fixture(scope="session")
def pose_bags(tmp_path_factory):
    """2 tasks x 3 synthetic demos whose bags record /object_poses (scene 0 and 1 share two objects)."""
    root = tmp_path_factory.mktemp("pose_bags")
    for t, names in SCENES.items():
        for d in range(3):
            ep = synthetic_episode(steps=14 + 2 * d, image_size=32, seed=10 * t + d, noise=0)
            ep.info = dataclasses.replace(ep.info, suite="synthetic", task=f"task_{t}", init_state_index=d)
            ep.object_poses = _poses(names, len(ep), 10 * t + d)
            write_episode(root / f"task_{t}" / f"demo_{d:03d}", ep)
    return root
