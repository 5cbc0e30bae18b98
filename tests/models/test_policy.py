"""The shared policy API (RoboSSM and ICRT): prefill/step vs one forward, state semantics, normalisation,
loss masking, MTL/language variants, and clear errors on bad input."""
import os

import numpy as np
import pytest
import torch

from robossm_ros.data.episode import Episode
from robossm_ros.models import (ICRTConfig, ICRTPolicy, RoboSSMConfig, RoboSSMPolicy, compute_normalization,
                                dilate)

S = 32  # the tiny preset's image size


def episode(T, seed=0, size=S):
    r = np.random.default_rng(seed)
    return Episode(r.integers(0, 256, (T, size, size, 3), dtype=np.uint8),
                   r.integers(0, 256, (T, size, size, 3), dtype=np.uint8),
                   r.normal(size=(T, 7)), r.normal(size=(T, 2)), r.uniform(-1, 1, (T, 7)),
                   np.arange(T, dtype=np.int64) * 50_000_000)


def make(kind, variant="icil", seed=0, **kw):
    torch.manual_seed(seed)
    if kind == "robossm":
        return RoboSSMPolicy(RoboSSMConfig.from_name("tiny", variant=variant, **kw)).double()
    return ICRTPolicy(ICRTConfig.from_name("tiny", variant=variant, **kw)).double()


def batch_of(episodes, language=None):
    cat = lambda f: torch.from_numpy(np.concatenate([f(e) for e in episodes]))[None]  # noqa: E731
    b = {"agentview": cat(lambda e: e.agentview), "wrist": cat(lambda e: e.wrist),
         "proprio": cat(lambda e: e.proprio).float(), "actions": cat(lambda e: e.actions).float(),
         "mask": torch.ones(1, sum(len(e) for e in episodes), dtype=torch.bool)}
    if language is not None:
        b["language"] = torch.as_tensor(language, dtype=torch.float32).reshape(1, -1)
    return b


def obs_at(ep, t):
    return {"agentview": ep.agentview[t], "wrist": ep.wrist[t], "proprio": ep.proprio[t]}


def stats():
    r = np.random.default_rng(5)
    return {"proprio": {"mean": r.normal(size=9).tolist(), "std": r.uniform(0.5, 2, 9).tolist()},
            "actions": {"mean": r.normal(size=7).tolist(), "std": r.uniform(0.1, 1, 7).tolist()}}


def rollout(policy, state, ep, n, gamma=1.0):
    acts = []
    for t in range(n):
        a, state = policy.step(obs_at(ep, t), state, gamma)
        acts.append(a)
    return np.stack(acts), state


KINDS = ["robossm", "icrt"]


@pytest.mark.parametrize("kind", KINDS)
def test_prefill_then_steps_equal_one_forward(kind):
    p = make(kind)
    p.set_normalization(stats())
    prompt, query = [episode(11, 1), episode(6, 2)], episode(9, 3)
    acts, state = rollout(p, p.prefill(prompt), query, 9)
    assert acts.dtype == np.float64 and acts.shape == (9, 7)
    assert state.steps == 26 and state.prompt_demos == 2 and state.prompt_steps == 17
    with torch.no_grad():
        feats = p.encode(batch_of(prompt + [query]))
        full = p.normalizer.unnormalize_actions(p.head(feats))[0, -9:].numpy()
    np.testing.assert_allclose(acts, full, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("kind", KINDS)
def test_predict_actions_along_an_episode_equals_stepping(kind):
    p = make(kind)
    p.set_normalization(stats())
    state = p.prefill([episode(7, 1), episode(5, 2)])
    query = episode(8, 3)
    stepped, _ = rollout(p, state, query, 8)
    np.testing.assert_allclose(p.predict_actions(query, state), stepped, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="PolicyState"):
        p.predict_actions(query, None)


@pytest.mark.parametrize("kind", KINDS)
def test_extending_a_prompt_state_equals_prefilling_all_demos(kind):
    p = make(kind)
    demos = [episode(5, 1), episode(8, 2), episode(3, 4)]
    once = p.prefill(demos)
    first = p.prefill(demos[:1])
    grown = p.prefill(demos[1:], state=first)
    assert grown.prompt_demos == 3 and first.prompt_demos == 1
    q = episode(4, 9)
    a1, _ = rollout(p, once, q, 4)
    a2, _ = rollout(p, grown, q, 4)
    np.testing.assert_allclose(a1, a2, rtol=1e-9, atol=1e-9)
    a3, _ = rollout(p, p.prefill(demos[1:2], state=first), q, 2)  # ``first`` still usable after extending
    assert np.all(np.isfinite(a3))


@pytest.mark.parametrize("kind", KINDS)
def test_one_prompt_state_serves_many_episodes(kind):
    p = make(kind)
    prompt = p.prefill([episode(7, 1)])
    keep = prompt.clone()
    q1, q2 = episode(6, 2), episode(6, 3)
    a1, _ = rollout(p, prompt, q1, 6)
    b, _ = rollout(p, prompt, q2, 6)  # a second episode from the same (uncopied) state
    a1_again, _ = rollout(p, prompt, q1, 6)
    a1_clone, _ = rollout(p, keep, q1, 6)
    np.testing.assert_array_equal(a1, a1_again)
    np.testing.assert_array_equal(a1, a1_clone)
    assert not np.allclose(a1, b)


@pytest.mark.parametrize("kind", KINDS)
def test_time_dilation_equals_repeated_frames(kind):
    p = make(kind)
    ep = episode(5, 1)
    q = episode(3, 2)
    a1, s1 = rollout(p, p.prefill([ep], time_dilation=3), q, 3)
    a2, s2 = rollout(p, p.prefill([dilate(ep, 3)]), q, 3)
    assert s1.prompt_steps == s2.prompt_steps == 15
    np.testing.assert_allclose(a1, a2, rtol=1e-9, atol=1e-9)
    assert len(dilate(ep, 2)) == 10 and np.array_equal(dilate(ep, 2).agentview[1], ep.agentview[0])


def test_gamma_changes_robossm_and_is_rejected_by_icrt():
    p = make("robossm")
    st = p.prefill([episode(10, 1)])
    a1, _ = p.step(obs_at(episode(1, 2), 0), st, gamma=1.0)
    a2, _ = p.step(obs_at(episode(1, 2), 0), p.prefill([episode(10, 1)], gamma=0.5), gamma=0.5)
    assert np.abs(a1 - a2).max() > 1e-8
    with pytest.raises(ValueError, match="gamma"):
        p.step(obs_at(episode(1, 2), 0), st, gamma=0.0)
    icrt = make("icrt")
    with pytest.raises(ValueError, match="gamma"):
        icrt.prefill([episode(4, 1)], gamma=0.7)


@pytest.mark.parametrize("kind", KINDS)
def test_loss_ignores_padding_and_uses_normalised_actions(kind):
    p = make(kind)
    st = stats()
    p.set_normalization(st)
    eps = [episode(6, 1), episode(6, 2)]
    b = batch_of(eps)
    b["mask"][:, 9:] = False
    loss, metrics = p(b)
    assert metrics["valid_steps"] == 9 and metrics["loss"] == pytest.approx(metrics["l1"])
    b2 = {k: v.clone() for k, v in b.items()}
    b2["actions"][:, 9:] = 100.0  # padded steps: anything goes
    b2["agentview"][:, 9:] = 0
    assert p(b2)[0].item() == pytest.approx(loss.item(), rel=1e-12)
    with torch.no_grad():
        pred = p.head(p.encode(b))[0, :9]
    mean, std = (torch.tensor(st["actions"][k], dtype=torch.float64) for k in ("mean", "std"))
    target = (b["actions"][0, :9].double() - mean) / std
    assert loss.item() == pytest.approx((pred - target).abs().mean().item(), rel=1e-9)
    loss.backward()
    assert all(q.grad is not None for q in p.parameters() if q.requires_grad)


def test_mse_loss_option():
    p = make("robossm", loss="mse")
    loss, m = p(batch_of([episode(5, 1)]))
    assert loss.item() == pytest.approx(m["mse"])


def test_normalisation_round_trips_raw_actions():
    p = make("robossm")
    st = stats()
    p.set_normalization(st)
    a = torch.randn(4, 7, dtype=torch.float64)
    torch.testing.assert_close(p.normalizer.unnormalize_actions(p.normalizer.actions(a)), a)
    assert p.normalization_stats() == st  # float64 model: the stats come back exactly
    for bad, match in [({"proprio": st["proprio"]}, "actions"),
                       ({**st, "actions": {"mean": [0.0] * 6, "std": [1.0] * 7}}, "actions.mean"),
                       ({**st, "proprio": {"mean": [0.0] * 9, "std": [0.0] * 9}}, "proprio.std"),
                       ({**st, "proprio": {"mean": [np.nan] * 9, "std": [1.0] * 9}}, "proprio.mean")]:
        with pytest.raises(ValueError, match=match):
            p.set_normalization(bad)


def test_compute_normalization():
    eps = [episode(5, 1), episode(7, 2)]
    st = compute_normalization(eps)
    acts = np.concatenate([e.actions for e in eps])
    np.testing.assert_allclose(st["actions"]["mean"], acts.mean(0))
    np.testing.assert_allclose(st["proprio"]["std"], np.concatenate([e.proprio for e in eps]).std(0))
    const = episode(4, 3)
    const.actions[:, 3] = 0.0
    assert compute_normalization([const])["actions"]["std"][3] == pytest.approx(1e-2)
    with pytest.raises(ValueError, match="no episodes"):
        compute_normalization([])


@pytest.mark.parametrize("kind", KINDS)
def test_mtl_variant_runs_without_prompts_on_language(kind):
    p = make(kind, variant="mtl")
    assert p.name == {"robossm": "mtl-ssm", "icrt": "mtl-tf"}[kind]
    lang_a, lang_b = np.random.default_rng(0).normal(size=(2, 384))
    q = episode(4, 1)
    a, _ = rollout(p, p.prefill([], language=lang_a), q, 4)
    b, _ = rollout(p, p.initial_state(lang_b), q, 4)
    assert not np.allclose(a, b)
    loss, _ = p(batch_of([q], language=lang_a))
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="without prompt"):
        p.prefill([episode(3, 2)], language=lang_a)
    with pytest.raises(ValueError, match="language"):
        p.initial_state(None)
    with pytest.raises(ValueError, match="language"):
        p(batch_of([q]))
    with pytest.raises(ValueError, match="language"):
        p.initial_state(np.zeros(100))


def test_language_variant_with_prompts():
    p = make("robossm", variant="icil-lang")
    assert p.name == "robossm-lang"
    lang = np.ones(384)
    st = p.prefill([episode(4, 1)], language=lang)
    a, _ = p.step(obs_at(episode(1, 2), 0), st)
    assert a.shape == (7,)
    with pytest.raises(ValueError, match="language"):
        p.prefill([episode(4, 1)])


def test_bf16_autocast_forward():
    torch.manual_seed(0)
    p = RoboSSMPolicy(RoboSSMConfig.from_name("tiny"))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = p(batch_of([episode(6, 1)]))
    loss.backward()
    assert torch.isfinite(loss)


# ------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("kind", KINDS)
def test_bad_batches_raise_naming_the_field(kind):
    p = make(kind)
    good = batch_of([episode(5, 1)])
    cases = [
        ("agentview", lambda b: b.pop("agentview"), "missing field 'agentview'"),
        ("wrist", lambda b: b.update(wrist=b["wrist"][:, :, :16]), r"batch\['wrist'\] must have shape"),
        ("proprio", lambda b: b.update(proprio=b["proprio"][..., :7]), r"batch\['proprio'\]"),
        ("proprio-nan", lambda b: b["proprio"].__setitem__((0, 2, 1), float("nan")), r"proprio.*NaN"),
        ("actions-inf", lambda b: b["actions"].__setitem__((0, 1, 0), float("inf")), r"actions.*NaN or inf"),
        ("actions-dtype", lambda b: b.update(actions=b["actions"].long()), r"actions.*floating"),
        ("agentview-dtype", lambda b: b.update(agentview=b["agentview"].float()), r"agentview.*uint8"),
        ("mask-dtype", lambda b: b.update(mask=b["mask"].long()), r"mask.*torch.bool"),
        ("mask-interior", lambda b: b["mask"].__setitem__((0, 1), False), "padding"),
        ("mask-empty", lambda b: b["mask"].fill_(False), "at least one valid"),
        ("numpy", lambda b: b.update(proprio=b["proprio"].numpy()), "must be a torch.Tensor"),
    ]
    for name, mutate, match in cases:
        b = {k: v.clone() for k, v in good.items()}
        mutate(b)
        with pytest.raises(ValueError, match=match):
            p(b)
    with pytest.raises(ValueError, match="dict"):
        p([1, 2])


@pytest.mark.parametrize("kind", KINDS)
def test_bad_prompts_and_observations_raise(kind):
    p = make(kind)
    with pytest.raises(ValueError, match="empty"):
        p.prefill([])
    with pytest.raises(ValueError, match="prompt\\[1\\].*64x64.*32x32"):
        p.prefill([episode(3, 1), episode(3, 2, size=64)])
    nan_ep = episode(3, 1)
    nan_ep.joint_pos[1, 2] = np.nan
    with pytest.raises(ValueError, match="prompt\\[0\\].*joint_pos.*finite.*nan"):
        p.prefill([nan_ep])
    short = episode(3, 1)
    short.wrist = short.wrist[:2]
    with pytest.raises(ValueError, match="prompt\\[0\\].*wrist"):
        p.prefill([short])
    with pytest.raises(ValueError, match="prompt\\[0\\] must be an Episode"):
        p.prefill([{"agentview": 1}])
    with pytest.raises(ValueError, match="time_dilation"):
        p.prefill([episode(3, 1)], time_dilation=0)
    st = p.prefill([episode(3, 1)])
    o = obs_at(episode(1, 2), 0)
    for key, value, match in [("wrist", None, "missing field 'wrist'"),
                              ("agentview", o["agentview"][:16], r"obs\['agentview'\] must be uint8"),
                              ("agentview", o["agentview"].astype(np.float32), r"obs\['agentview'\] must be uint8"),
                              ("proprio", o["proprio"][:8], r"obs\['proprio'\] must have shape"),
                              ("proprio", np.full(9, np.nan), r"obs\['proprio'\] contains NaN")]:
        bad = dict(o)
        if value is None:
            bad.pop(key)
        else:
            bad[key] = value
        with pytest.raises(ValueError, match=match):
            p.step(bad, st)
    with pytest.raises(ValueError, match="PolicyState"):
        p.step(o, None)


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_step_encoder_falls_back_to_eager(kind, monkeypatch):
    """compile_step routes the step's encoder through torch.compile; if compiling fails the step warns
    once and runs the same eager code (same actions)."""
    calls = []

    def broken(fn, **kw):
        def run(*a, **k):
            calls.append(1)
            raise RuntimeError("no compiler here")
        return run

    # RoboSSM's Longhorn step compiles (and falls back) too; each remembers its failure on its own policy
    monkeypatch.setattr(torch, "compile", broken)
    p, ep = make(kind), episode(6, seed=3)
    p.set_normalization(stats())
    ref, _ = rollout(p, p.prefill([episode(5, seed=4)]), ep, 4)
    p.set_runtime(compile_step=True)
    assert p.compile_step
    with pytest.warns(UserWarning, match="observation encoder"):
        got, _ = rollout(p, p.prefill([episode(5, seed=4)]), ep, 4)
    assert len(calls) == (2 if kind == "robossm" else 1)  # each tried once, then eager for good
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@pytest.mark.skipif(not os.environ.get("ROBOSSM_TEST_COMPILE"),
                    reason="opt-in (ROBOSSM_TEST_COMPILE=1): torch.compile takes 5-40 s")
@pytest.mark.parametrize("kind", KINDS)
def test_compiled_step_equals_eager(kind):
    p, ep = make(kind), episode(6, seed=3)
    p.set_normalization(stats())
    state = p.prefill([episode(5, seed=4)])
    ref, _ = rollout(p, state, ep, 4)
    p.set_runtime(compile_step=True)
    got, _ = rollout(p, state, ep, 4)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


@pytest.mark.parametrize("variant", ["icil", "mtl"])
def test_warm_up_step_keeps_nothing(variant):
    p = make("robossm", variant=variant)
    p.set_normalization(stats())
    state = p.prefill([episode(5, seed=4)]) if variant == "icil" else None
    before = None if state is None else [t.clone() for t in state.backbone.conv + state.backbone.ssm]
    assert p.warm_up_step(state, steps=2) >= 0
    if before is not None:
        after = state.backbone.conv + state.backbone.ssm
        assert len(before) == len(after) > 0 and all(torch.equal(a, b) for a, b in zip(before, after))


@pytest.mark.parametrize("kind", KINDS)
def test_with_keypoints_prefill_then_steps_equal_one_forward(kind):
    from robossm_ros.models.encoders import EncoderConfig

    enc = EncoderConfig(image_size=32, cnn_width=4, camera_feat=16, proprio_feat=8, language_feat=8, keypoints=4)
    p = make(kind, encoder=enc)
    p.set_normalization(stats())
    prompt, query = [episode(7, 1)], episode(5, 3)
    acts, _ = rollout(p, p.prefill(prompt), query, 5)
    with torch.no_grad():
        full = p.normalizer.unnormalize_actions(p.head(p.encode(batch_of(prompt + [query]))))[0, -5:].numpy()
    np.testing.assert_allclose(acts, full, rtol=1e-9, atol=1e-9)
