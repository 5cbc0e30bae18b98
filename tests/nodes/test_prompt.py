"""The policy node's prompt manager with a real (tiny, random-weight) policy: no ROS involved."""
from __future__ import annotations

import numpy as np
import pytest

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.policy_io import policy_obs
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


def test_a_prompt_holds_at_most_max_prompt_demos(prompt_bags, tmp_path):
    """Issue 20: prompt_bags listing one bag 20000 times grew the node to 24 GB. The bags are counted
    (a bag listed twice counts twice, live demos too) before any is read; beyond MAX_PROMPT_DEMOS the
    change is refused naming prompt_bags and the prompt stays as it was."""
    import time

    from robossm_ros.nodes.params import MAX_PROMPT_DEMOS

    bag_a, bag_b = map(str, prompt_bags)
    pm = PromptManager(load_policy(make_tiny_checkpoint(tmp_path / "ck")), image_size=(32, 32))
    pm.set_sources([bag_a])
    t0 = time.perf_counter()
    for sources in ([bag_a] + [bag_b] * MAX_PROMPT_DEMOS, [bag_b] * 20_000):  # an append; a rebuild
        with pytest.raises(ValueError, match=rf"prompt_bags: \d+ demonstrations.*at most {MAX_PROMPT_DEMOS}"):
            pm.set_sources(sources)
    assert time.perf_counter() - t0 < 30  # refused from the paths: no bag read
    assert pm.sources == [bag_a] and pm.n_demos == 1
    pm.add_live(read_episode(bag_b))
    with pytest.raises(ValueError, match=rf"{MAX_PROMPT_DEMOS} demonstrations besides the 1 the prompt keeps"):
        pm.set_sources([bag_b] * MAX_PROMPT_DEMOS)  # a rebuild keeps the live demo: one too many
    assert pm.n_demos == 2
    pm.set_sources([bag_b] * (MAX_PROMPT_DEMOS - 1))  # at the cap: fine
    assert pm.n_demos == MAX_PROMPT_DEMOS
    with pytest.raises(ValueError, match="already holds 64 demonstrations"):
        pm.add_live(read_episode(bag_b))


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


def test_a_multi_parameter_change_is_atomic(prompt_bags, tmp_path):
    """gamma=0.5 together with a bad prompt_bags used to be reported failed while the prompt had been
    rebuilt with gamma 0.5: now nothing changes unless everything succeeds."""
    bag_a, bag_b = map(str, prompt_bags)
    policy = load_policy(make_tiny_checkpoint(tmp_path / "ck"))
    ep = read_episode(bag_a)
    pm = PromptManager(policy, image_size=(32, 32))
    pm.set_sources([bag_a])
    before = _act(policy, pm.fresh_state(), ep)
    with pytest.raises(BagError, match="missing"):
        pm.update(sources=[bag_a, str(tmp_path / "missing")], gamma=0.5)
    assert pm.gamma == 1.0 and pm.sources == [bag_a] and pm.n_demos == 1
    np.testing.assert_array_equal(before, _act(policy, pm.fresh_state(), ep))
    assert "2 demos" in pm.update(sources=[bag_a, bag_b], gamma=0.5)  # both at once: one prefill
    ref = PromptManager(policy, gamma=0.5, image_size=(32, 32))
    ref.set_sources([bag_a, bag_b])
    np.testing.assert_allclose(_act(policy, pm.fresh_state(), ep), _act(policy, ref.fresh_state(), ep),
                               rtol=1e-5, atol=1e-6)


def test_a_prompt_bag_with_a_huge_joint_is_refused_naming_it(prompt_bags, tmp_path):
    """A finite 1e38 joint in a prompt bag overflowed float32 after normalisation and poisoned the prompt
    state for good; now the bag is refused, named, and the prompt stays usable."""
    from robossm_ros.data.bag_write import write_episode

    bag_a = str(prompt_bags[0])
    policy = load_policy(make_tiny_checkpoint(tmp_path / "ck"))
    policy.set_normalization({"proprio": {"mean": [0.0] * 9, "std": [0.2] * 7 + [0.01] * 2},
                              "actions": {"mean": [0.0] * 7, "std": [1.0] * 7}})
    ep = read_episode(bag_a)
    pm = PromptManager(policy, image_size=(32, 32))
    pm.set_sources([bag_a])
    huge = read_episode(bag_a)
    huge.gripper[4, 1] = 1e38
    # the bag writer may refuse such a value itself; the policy's own check must hold regardless
    try:
        bad = str(write_episode(tmp_path / "huge_bag", huge))
    except ValueError:
        bad = None
    if bad is not None:
        with pytest.raises(ValueError, match="huge_bag") as exc:
            pm.set_sources([bag_a, bad])
        assert "gripper[1]" in str(exc.value)
    with pytest.raises(ValueError, match="live recording: field 'gripper' must be at most 1e\\+06"):
        pm.add_live(huge)  # the episode check refuses it first
    # the model-dtype check behind it: a value the episode check lets through can still overflow
    # (a float16 model, a tinier std); simulated with a std of 1e-34
    policy.normalizer.proprio_std[8] = 1e-34
    huge.gripper[4, 1] = 1e5
    with pytest.raises(ValueError, match="live recording: step 4: gripper\\[1\\] = 100000 is not finite in float32"):
        pm.add_live(huge)
    assert pm.n_demos == 1
    policy.normalizer.proprio_std[8] = 0.01
    assert np.all(np.isfinite(_act(policy, pm.fresh_state(), ep)))


def test_warm_up_runs_the_fused_kernels_a_prefill_and_steps(monkeypatch, tmp_path):
    import robossm_ros.models.policy as policy_module
    from robossm_ros.models.policy_encoding import PREFILL_ENCODE_CHUNK
    from robossm_ros.nodes.prompt import warm_up

    calls = []
    fused = {"warm_up": lambda: calls.append("fused") or True}
    monkeypatch.setattr(policy_module, "warm_up_fused", lambda: fused["warm_up"]())
    policy = load_policy(make_tiny_checkpoint(tmp_path / "ck"))
    monkeypatch.setattr(policy, "warm_up_step", lambda *a, **k: calls.append("steps") or 0.0)
    real_prefill = policy.prefill
    monkeypatch.setattr(policy, "prefill", lambda eps, **k: calls.append(len(eps[0])) or real_prefill(eps, **k))
    msg = warm_up(policy)
    # the warm-up prompt: a full encoder chunk and a partial one
    assert calls[0] == "fused" and calls[-1] == "steps" and calls[1] > PREFILL_ENCODE_CHUNK, calls
    assert "fused Longhorn kernels" in msg and "prefill" in msg
    fused["warm_up"] = lambda: (_ for _ in ()).throw(RuntimeError("no compiler"))
    assert "failed to warm up (RuntimeError: no compiler)" in warm_up(policy)  # never stops the node
