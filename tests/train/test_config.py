"""TrainConfig: model names from the one registry, the earlier spellings still read."""
import argparse

import pytest

from robossm_ros.train import cli
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.factory import untrained_policy


@pytest.mark.parametrize("name, earlier, model_type", [("mtl-ssm", "mtl_ssm", "robossm"),
                                                        ("mtl-tf", "mtl_tf", "icrt")])
def test_an_mtl_baseline_has_one_name(name, earlier, model_type):
    parser = argparse.ArgumentParser()
    cli.register(parser)
    for given in (name, earlier):
        cfg = cli.config_from_args(parser.parse_args(["--bags", "b", "--model", given, "--size", "tiny",
                                                      "--image-size", "32"]))
        assert (cfg.model, cfg.model_type, cfg.variant) == (name, model_type, "mtl")
        assert cfg.language and cfg.prompt_demos == 0
        policy = untrained_policy(cfg)
        assert policy.name == name and policy.model_type == model_type and not policy.config.use_prompts


@pytest.mark.parametrize("language, variant, name", [(False, "icil", "robossm"), (True, "icil-lang", "robossm-lang")])
def test_a_prompted_model_takes_its_variant_from_the_language_flag(language, variant, name):
    cfg = TrainConfig(model="robossm", size="tiny", image_size=32, language=language)
    assert (cfg.model_type, cfg.variant) == ("robossm", variant)
    assert untrained_policy(cfg).name == name
