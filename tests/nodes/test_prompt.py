"""The policy node's prompt manager with a real (tiny, random-weight) policy: no ROS involved."""
from __future__ import annotations

import numpy as np
import pytest

from robossm_ros.data.bagio import BagError, read_episode
from robossm_ros.eval.rollout import policy_obs
from robossm_ros.models.checkpoint import load_policy
from robossm_ros.nodes.prompt import PromptManager

from .conftest import make_tiny_checkpoint


def _act(policy, state, ep, k=3):
    obs = policy_obs({"agentview": ep.agentview[k], "wrist": ep.wrist[k], "joint_pos": ep.joint_pos[k],
                      "gripper": ep.gripper[k]})
    return policy.step(obs, state)[0]


@pytest.mark.parametrize("model_type", ["robossm", "icrt"])
def test_extend_equals_rebuild_and_clear(model_type, prompt_bags, tmp_path):
    bag_a, bag_b = map(str, prompt_bags)
    policy = load_policy(make_tiny_checkpoint(tmp_path / model_type, model_type))
    ep_a, ep_b = read_episode(bag_a), read_episode(bag_b)

    grown = PromptManager(policy, image_size=(32, 32))
    grown.set_sources([bag_a])
    grown.set_sources([bag_a, bag_b])  # an append: extends the kept state with bag_b only
    whole = PromptManager(policy, image_size=(32, 32))
    whole.set_sources([bag_b, bag_a])
    whole.set_sources([bag_a, bag_b])  # not an append: rebuilt from scratch in the new order
    assert grown.n_demos == whole.n_demos == 2 and grown.n_steps == len(ep_a) + len(ep_b)
    np.testing.assert_allclose(_act(policy, grown.fresh_state(), ep_a), _act(policy, whole.fresh_state(), ep_a),
                               rtol=1e-4, atol=1e-5)
    reordered = PromptManager(policy, image_size=(32, 32))
    reordered.set_sources([bag_b, bag_a])
    assert not np.allclose(_act(policy, reordered.fresh_state(), ep_a), _act(policy, whole.fresh_state(), ep_a))

    # live demos stay after the bags when the bag list is replaced
    grown.add_live(ep_b)
    grown.set_sources([bag_b])
    assert [d.live for d in grown.demos] == [False, True] and grown.n_steps == 2 * len(ep_b)
    # a bad source leaves the prompt as it was
    with pytest.raises(BagError, match="missing"):
        grown.set_sources([bag_b, str(tmp_path / "missing")])
    assert grown.n_demos == 2 and grown.sources == [bag_b]
    # a fresh state is a copy: stepping it does not change the prompt state
    s = grown.fresh_state()
    before = _act(policy, grown.fresh_state(), ep_a)
    policy.step(policy_obs({"agentview": ep_a.agentview[0], "wrist": ep_a.wrist[0], "joint_pos": ep_a.joint_pos[0],
                            "gripper": ep_a.gripper[0]}), s)
    np.testing.assert_array_equal(before, _act(policy, grown.fresh_state(), ep_a))
    assert "0 demos" in grown.clear() and grown.n_steps == 0
    assert _act(policy, grown.fresh_state(), ep_a).shape == (7,)  # acts with an empty prompt


def test_image_size_is_checked(prompt_bags, tmp_path):
    policy = load_policy(make_tiny_checkpoint(tmp_path / "ck"))
    pm = PromptManager(policy, image_size=(64, 64))
    with pytest.raises(BagError, match="expected 64x64"):
        pm.set_sources([str(prompt_bags[0])])
    with pytest.raises(ValueError, match="the policy needs 64x64"):
        pm.add_live(read_episode(prompt_bags[0]))


def test_language_checkpoints_w_lang_and_mtl(prompt_bags, tmp_path):
    """`w/ lang`: the instruction (a parameter, else the first bag's demo_info) conditions the prompt
    state; MTL: language only, demonstrations are refused with a clear error."""
    from robossm_ros.nodes.prompt import instruction_embedding, instruction_from_bags

    bag_a = str(prompt_bags[0])
    ep = read_episode(bag_a)
    assert instruction_from_bags([bag_a]) == "a synthetic demonstration"
    from_bag, text = instruction_embedding("", [bag_a])
    assert text == "a synthetic demonstration" and from_bag.shape == (384,)
    other, _ = instruction_embedding("pick up the ketchup and place it in the basket", [bag_a])
    with pytest.raises(ValueError, match="instruction"):
        instruction_embedding("", [])

    lang = load_policy(make_tiny_checkpoint(tmp_path / "lang", variant="icil-lang"))
    a = PromptManager(lang, image_size=(32, 32), language=from_bag)
    a.set_sources([bag_a])
    b = PromptManager(lang, image_size=(32, 32), language=other)
    b.set_sources([bag_a])
    assert not np.allclose(_act(lang, a.fresh_state(), ep), _act(lang, b.fresh_state(), ep))
    b.set_language(from_bag)  # rebuilt with the other instruction: now the same state
    np.testing.assert_allclose(_act(lang, a.fresh_state(), ep), _act(lang, b.fresh_state(), ep), rtol=1e-5, atol=1e-6)

    mtl = load_policy(make_tiny_checkpoint(tmp_path / "mtl", model_type="icrt", variant="mtl"))
    pm = PromptManager(mtl, image_size=(32, 32), language=from_bag)
    assert not pm.takes_demos and "MTL" in pm.describe()
    with pytest.raises(ValueError, match="MTL policy"):
        pm.set_sources([bag_a])
    with pytest.raises(ValueError, match="MTL policy"):
        pm.add_live(ep)
    assert np.all(np.isfinite(_act(mtl, pm.fresh_state(), ep)))
