"""What an episode starts from (instruction embedding + prompt state): one rule, for every caller."""
import numpy as np
import pytest
import torch

from robossm_ros.data.episode import Episode
from robossm_ros.models import conditioning
from robossm_ros.models.conditioning import prompt_state, task_language
from robossm_ros.models.robossm import RoboSSMConfig, RoboSSMPolicy


def episode(T, seed):
    r = np.random.default_rng(seed)
    img = lambda: r.integers(0, 256, (T, 32, 32, 3), dtype=np.uint8)  # noqa: E731
    return Episode(img(), img(), r.normal(size=(T, 7)), r.normal(size=(T, 2)), r.uniform(-1, 1, (T, 7)),
                   np.arange(T, dtype=np.int64))


def policy(variant):
    torch.manual_seed(0)
    return RoboSSMPolicy(RoboSSMConfig.from_name("tiny", variant=variant)).double()


def same(a, b):
    for x, y in zip(a.backbone.ssm + a.backbone.conv, b.backbone.ssm + b.backbone.conv):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert (a.prompt_demos, a.prompt_steps) == (b.prompt_demos, b.prompt_steps)
    assert (a.language is None) == (b.language is None)
    if a.language is not None:
        torch.testing.assert_close(a.language, b.language, rtol=0, atol=0)


def test_task_language_embeds_only_for_a_policy_with_language(monkeypatch):
    calls = []
    monkeypatch.setattr(conditioning, "embed", lambda s: calls.append(s) or np.ones((1, 384), np.float32))
    assert task_language(policy("icil"), "pick up the milk") is None and calls == []  # no language model
    assert task_language(policy("icil-lang"), "pick up the milk").shape == (384,) and calls == [["pick up the milk"]]


def test_prompt_state_folds_the_prompt_in_order_and_mtl_ignores_it():
    demos, lang = [episode(5, 1), episode(4, 2)], np.linspace(-1, 1, 384)
    p = policy("icil")
    same(prompt_state(p, demos, gamma=0.5, time_dilation=2), p.prefill(demos, gamma=0.5, time_dilation=2))
    same(prompt_state(p, []), p.initial_state())  # no demonstration yet
    lp = policy("icil-lang")
    same(prompt_state(lp, demos, lang), lp.prefill(demos, language=lang))
    mtl = policy("mtl")
    same(prompt_state(mtl, demos, lang), mtl.initial_state(lang))  # demonstrations ignored
    with pytest.raises(ValueError, match="language"):
        prompt_state(lp, demos)  # a policy with language needs its instruction's embedding
