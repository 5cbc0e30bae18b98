import numpy as np
import pytest

from robossm_ros.data.bag_read import read_episode
from robossm_ros.train.cache import build_cache
from robossm_ros.train.dataset import Augment, ICILDataset, collate


def test_cache_round_trip_and_reuse(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    assert cache.tasks == ["task_0", "task_1", "task_2"]
    assert len(cache.episodes) == 12
    bag = cache.episodes[5].bag
    ep = read_episode(bag)
    f = cache.frames(5)
    np.testing.assert_array_equal(f["agentview"], ep.agentview)
    np.testing.assert_array_equal(f["wrist"], ep.wrist)
    np.testing.assert_allclose(f["proprio"], ep.proprio.astype(np.float32))
    np.testing.assert_allclose(f["actions"], ep.actions.astype(np.float32))
    mtime = (tmp_path / "c" / "index.json").stat().st_mtime_ns
    again = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    assert again.fingerprint == cache.fingerprint
    assert (tmp_path / "c" / "index.json").stat().st_mtime_ns == mtime  # reused, not rebuilt


def test_cache_rebuilds_when_bags_change(demo_bags, tmp_path):
    import shutil

    bags = tmp_path / "bags"
    shutil.copytree(demo_bags, bags)
    first = build_cache([bags], tmp_path / "c", 32, quiet=True)
    shutil.rmtree(bags / "task_2" / "demo_003")
    second = build_cache([bags], tmp_path / "c", 32, quiet=True)
    assert second.fingerprint != first.fingerprint
    assert len(second.episodes) == 11


def test_cache_rejects_other_image_size(demo_bags, tmp_path):
    with pytest.raises(ValueError, match="expects 128x128"):
        build_cache([demo_bags], tmp_path / "c", 128, quiet=True)
    assert not (tmp_path / "c").exists()


def test_samples_are_same_task_prompt_plus_query(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    eps = list(range(len(cache.episodes)))
    ds = ICILDataset(cache, eps, prompt_demos=2, seed=3)
    for k in range(len(ds)):
        s = ds[k]
        q = ds.queries[k]
        n_query = cache.episodes[q].length
        assert s["query_mask"].sum() == n_query and s["query_mask"][-n_query:].all()
        np.testing.assert_array_equal(s["agentview"][-n_query:], cache.frames(q)["agentview"])
        # the prompt is made of two other demos of the query's task
        prompt_len = len(s["actions"]) - n_query
        lengths = {cache.episodes[i].length for i in cache.episodes_of(cache.episodes[q].task) if i != q}
        assert any(prompt_len == a + b for a in lengths for b in lengths)
    # deterministic per (seed, epoch, index), different across epochs
    a = ds[4]["actions"]
    np.testing.assert_array_equal(a, ds[4]["actions"])
    orders = set()
    for e in range(4):
        ds.set_epoch(e)
        orders.add(tuple(ds.order()))
    assert len(orders) > 1


def test_too_few_demos_for_prompt(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    with pytest.raises(ValueError, match="prompt_demos=4"):
        ICILDataset(cache, list(range(12)), prompt_demos=4)


def test_augment_jitters_and_masks():
    rng = np.random.default_rng(0)
    frames = np.full((6, 64, 64, 3), 128, np.uint8)
    frames[:, :, :32] = 60
    out = Augment(max_masks=8)(frames, rng)
    assert out.dtype == np.uint8 and out.shape == frames.shape
    assert not np.array_equal(out, frames)
    side = 64 // 8
    # masks are side x side squares of zeros: every zero run in a masked row is a multiple of the side
    out0 = Augment(jitter=0.0, max_masks=1)(frames, np.random.default_rng(1))
    zeros = (out0 == 0).all(-1)
    for t in range(len(frames)):
        n = zeros[t].sum()
        assert n in (0, side * side)
    assert Augment(jitter=0.0, max_masks=0)(frames, rng).tolist() == frames.tolist()


def test_collate_pads_and_masks(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    ds = ICILDataset(cache, list(range(12)), prompt_demos=1)
    b = collate([ds[0], ds[5]])
    T = b["mask"].shape[1]
    assert b["agentview"].shape == (2, T, 32, 32, 3)
    assert b["mask"].sum(1).tolist() == [len(ds[0]["actions"]), len(ds[5]["actions"])]
    assert b["actions"][~b["mask"]].abs().sum() == 0


def test_lead_gripper_moves_only_the_gripper_command_earlier():
    from robossm_ros.train.dataset import lead_gripper

    a = np.zeros((8, 7))
    a[:, :6] = np.arange(48).reshape(8, 6)
    a[:, 6] = [-1, -1, -1, -1, 1, 1, 1, -1]  # close at step 4, open again at step 7
    led = lead_gripper(a, 2)
    np.testing.assert_array_equal(led[:, :6], a[:, :6])
    np.testing.assert_array_equal(led[:, 6], [-1, -1, 1, 1, 1, -1, -1, -1])
    np.testing.assert_array_equal(lead_gripper(a, 0), a)
    np.testing.assert_array_equal(lead_gripper(a, 50)[:, 6], [-1] * 8)  # longer than the demo: its last command
    np.testing.assert_array_equal(a[:, 6], [-1, -1, -1, -1, 1, 1, 1, -1])  # the input is not modified


def test_samples_carry_the_led_gripper_labels(demo_bags, tmp_path):
    from robossm_ros.train.dataset import lead_gripper

    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    eps = list(range(len(cache.episodes)))
    plain, led = ICILDataset(cache, eps, prompt_demos=1, seed=3), ICILDataset(cache, eps, 1, seed=3, gripper_lead=3)
    s, t = plain[2], led[2]
    np.testing.assert_array_equal(s["actions"][:, :6], t["actions"][:, :6])
    n_query = cache.episodes[led.queries[2]].length
    expect = lead_gripper(cache.frames(led.queries[2])["actions"], 3)
    np.testing.assert_allclose(t["actions"][-n_query:], expect.astype(np.float32))
    assert (s["actions"][:, 6] != t["actions"][:, 6]).any()


def test_policy_rollouts_are_training_queries_never_prompts(demo_bags, tmp_path):
    """A DAgger bag (a policy's rollout labelled by the expert) is a query only: no sample's prompt holds it,
    the validation split never takes it, and an unsuccessful one is no demonstration either."""
    import dataclasses
    import shutil

    from robossm_ros.data.bag_write import write_episode
    from robossm_ros.data.cli import synthetic_episode
    from robossm_ros.train.trainer import split_episodes

    bags = tmp_path / "bags"
    shutil.copytree(demo_bags, bags)
    for d, success in ((1500, False), (1501, True)):
        ep = synthetic_episode(steps=60, image_size=32, seed=d, noise=0)
        ep.info = dataclasses.replace(ep.info, suite="synthetic", task="task_1", init_state_index=d,
                                      success=success, generation={"dagger": {"beta": 0.0}})
        write_episode(bags / "task_1" / f"demo_{d}", ep)
    cache = build_cache([bags], tmp_path / "c", 32, quiet=True)
    rollouts = [i for i, e in enumerate(cache.episodes) if not e.prompt]
    assert sorted(cache.episodes[i].init_state_index for i in rollouts) == [1500, 1501]
    assert cache.episodes_of("task_1", prompt=False) == rollouts
    train, val = split_episodes(cache, cache.tasks, val_demos=1)
    assert set(rollouts) <= set(train) and not set(rollouts) & set(val)
    ds = ICILDataset(cache, train, prompt_demos=2, seed=0)
    for k in range(len(ds)):
        # every prompt is two of the task's demonstrations (16-25 steps each), never a 60-step rollout
        assert int((~ds[k]["query_mask"]).sum()) <= 2 * 25
    assert {ds.queries[k] for k in range(len(ds))} >= set(rollouts)
    assert all(cache.episodes[i].prompt for pool in ds.by_task.values() for i in pool)
    # --gripper-lead moves the demonstrations' gripper labels; a rollout keeps the expert's label of each state
    from robossm_ros.train.dataset import lead_gripper

    led = ICILDataset(cache, train, prompt_demos=2, seed=0, gripper_lead=3)
    for k, q in enumerate(led.queries):
        n, recorded = cache.episodes[q].length, np.asarray(cache.frames(q)["actions"])
        want = recorded if q in rollouts else lead_gripper(recorded, 3)
        np.testing.assert_array_equal(led[k]["actions"][-n:], want.astype(np.float32))


def test_varied_prompt_lengths_are_drawn_per_sample_and_capped(demo_bags, tmp_path):
    cache = build_cache([demo_bags], tmp_path / "c", 32, quiet=True)
    eps = list(range(len(cache.episodes)))  # 3 tasks x 4 demos: a query has 3 others
    fixed = ICILDataset(cache, eps, prompt_demos=2, seed=3)
    assert {len(fixed.draw(k)[0]) - 1 for k in range(len(fixed))} == {2}
    varied = ICILDataset(cache, eps, prompt_demos=1, seed=3, prompt_demos_max=5)
    counts = []
    for epoch in range(6):
        varied.set_epoch(epoch)
        for k in range(len(varied)):
            episodes, _ = varied.draw(k)
            q = varied.queries[k]
            assert episodes[-1] == q and q not in episodes[:-1] and len(set(episodes)) == len(episodes)
            assert {cache.episodes[i].task for i in episodes} == {cache.episodes[q].task}
            counts.append(len(episodes) - 1)
            s = varied[k]  # the sample is made of exactly the drawn episodes
            assert len(s["actions"]) == sum(cache.episodes[i].length for i in episodes)
            assert varied.draw(k)[0] == episodes  # deterministic per (seed, epoch, k)
    assert set(counts) == {1, 2, 3}  # drawn from 1..5, capped at the 3 other demos
