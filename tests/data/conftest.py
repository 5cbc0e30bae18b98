"""Fixtures of the bag tests: one random episode per module and its bag, written afresh per test."""
from __future__ import annotations

from pathlib import Path

import pytest

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.episode import Episode
from tests.data.bag_helpers import random_episode


@pytest.fixture(scope="module")
def episode() -> Episode:
    return random_episode()


@pytest.fixture()
def bag(tmp_path, episode) -> Path:
    return write_episode(tmp_path / "demo_000", episode)

