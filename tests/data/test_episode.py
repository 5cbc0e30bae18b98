"""The camera image size has one home (robossm_ros.data.episode): every default and every check follows it."""
from __future__ import annotations

import argparse
import inspect

import pytest

from robossm_ros.data.episode import IMAGE_SIZE, IMAGE_SIZE_RANGE, check_image_size


def test_check_image_size_accepts_the_range_and_names_what_is_wrong():
    lo, hi = IMAGE_SIZE_RANGE
    assert check_image_size(lo) == lo and check_image_size(hi) == hi and lo <= IMAGE_SIZE <= hi
    for bad in (lo - 1, hi + 1, 64.0, True, "64"):
        with pytest.raises(ValueError, match=rf"my_size must be an int in \[{lo}, {hi}\]"):
            check_image_size(bad, "my_size")


def _default(parser_of, flag: str):
    parser = argparse.ArgumentParser()
    parser_of(parser)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for p in sub.choices.values():
        for a in p._actions:
            if flag in a.option_strings:
                return a.default
    raise AssertionError(f"no {flag}")


def test_every_default_image_size_is_the_home_s():
    from robossm_ros.data import cli as bags_cli
    from robossm_ros.models.encoders import EncoderConfig
    from robossm_ros.sim.demos import GenerateConfig, run_attempt
    from robossm_ros.sim.libero_env import LiberoEnv
    from robossm_ros.train.config import TrainConfig

    assert EncoderConfig().image_size == TrainConfig().image_size == IMAGE_SIZE
    for fn in (LiberoEnv.__init__, run_attempt, bags_cli.synthetic_episode):
        assert inspect.signature(fn).parameters["image_size"].default == IMAGE_SIZE, fn
    assert GenerateConfig.__dataclass_fields__["image_size"].default == IMAGE_SIZE
    assert _default(bags_cli.register, "--image-size") == IMAGE_SIZE  # demos: its option reads GenerateConfig


def test_every_check_of_an_image_size_is_the_home_s():
    from robossm_ros.models.encoders import EncoderConfig
    from robossm_ros.sim.libero_env import LiberoEnv
    from robossm_ros.train.config import TrainConfig

    lo, hi = IMAGE_SIZE_RANGE
    for bad in (lo - 1, hi + 1):
        for make in (lambda s: EncoderConfig(image_size=s), lambda s: TrainConfig(size="tiny", image_size=s),
                     lambda s: LiberoEnv("libero_object", "any_task", image_size=s)):
            with pytest.raises(ValueError, match=rf"image_size( must be an int in |={bad}: expected a value in )\[{lo}, {hi}\]"):
                make(bad)
    assert EncoderConfig(image_size=lo).image_size == TrainConfig(size="tiny", image_size=lo).image_size == lo
