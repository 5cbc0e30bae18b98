"""The LIBERO wrapper: canonical observation, upright images, action checks, reproducible resets."""
import numpy as np
import pytest

from robossm_ros.sim.libero_env import LiberoEnv, validate_action

TASK = "pick_up_the_alphabet_soup_and_place_it_in_the_basket"


@pytest.mark.parametrize("action, match", [
    (np.zeros(6), "shape"),
    (np.zeros((1, 7)), "shape"),
    ([0, 0, 0, 0, 0, 0, float("nan")], "finite"),
    ([0, 0, 0, 0, 0, 0, float("inf")], "finite"),
    ([0, 0, 1.5, 0, 0, 0, 0], r"\[2\]"),
    ([-1.01, 0, 0, 0, 0, 0, 0], "lie in"),
    ("forward", "7 numbers"),
    ([0, 0, 0, 0, 0, 0, None], "finite"),
])
def test_bad_actions_are_rejected(action, match):
    with pytest.raises(ValueError, match=match):
        validate_action(action)


def test_good_action_passes_through():
    a = validate_action([1, -1, 0.5, 0, 0, 0, -1])
    assert a.dtype == np.float64 and a.shape == (7,)


def test_cheap_errors_before_building():
    with pytest.raises(KeyError, match="project suites"):
        LiberoEnv("libero_objects", TASK)
    with pytest.raises(KeyError, match="not in LIBERO benchmark"):
        LiberoEnv("libero_object", "pick_up_the_moon")
    with pytest.raises(ValueError, match="image_size"):
        LiberoEnv("libero_object", TASK, image_size=0)
    env = LiberoEnv("libero_object", TASK)
    assert env.language == "pick up the alphabet soup and place it in the basket"
    assert env.max_steps == 280 and env.n_init_states == 50
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(7))
    with pytest.raises(IndexError, match="init_state_index"):
        env.reset(50)
    with pytest.raises(ValueError, match="shape"):  # the action is checked first
        env.step(np.zeros(3))
    assert env._env is None  # none of this built a simulator


def test_importing_the_sim_package_is_cheap():
    import subprocess
    import sys

    code = ("import sys, robossm_ros.sim.libero_env, robossm_ros.sim.suites,"
            " robossm_ros.sim.experts, robossm_ros.sim.demos, robossm_ros.sim.cli;"
            " bad = [m for m in ('libero', 'robosuite', 'rclpy') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.fixture(scope="module")
def env():
    e = LiberoEnv("libero_object", TASK, image_size=64, cameras=True)
    yield e
    e.close()


@pytest.mark.sim
def test_canonical_observation(env):
    obs = env.reset(0)
    assert env.t == 0
    for cam in ("agentview", "wrist"):
        assert obs[cam].dtype == np.uint8 and obs[cam].shape == (64, 64, 3)
        assert obs[cam].flags["C_CONTIGUOUS"] and obs[cam].std() > 5
    assert obs["joint_pos"].dtype == np.float64 and obs["joint_pos"].shape == (7,)
    assert obs["gripper"].dtype == np.float64 and obs["gripper"].shape == (2,)
    assert obs["gripper"][0] > 0.03  # settled with the gripper open
    priv = obs["privileged"]
    assert {"alphabet_soup_1", "basket_1"} <= set(priv["objects"])
    assert "basket_1_contain_region" in priv["sites"]
    assert priv["eef_pos"].shape == (3,) and priv["eef_mat"].shape == (3, 3)
    assert env.goal_predicates() == [("in", "alphabet_soup_1", "basket_1_contain_region")]
    assert env.goal_progress() == [False] and not env.check_success()
    obs, done, success = env.step(np.array([0, 0, 1.0, 0, 0, 0, -1]))
    assert env.t == 1 and not done and not success
    assert obs["privileged"]["eef_pos"][2] > priv["eef_pos"][2]  # +dz moved the hand up


@pytest.mark.sim
def test_images_are_upright(env):
    """Compare with MuJoCo's own renderer (rows top-first) of the same camera and state."""
    import mujoco

    obs = env.reset(0)
    model, data = env.sim.model._model, env.sim.data._data
    renderer = mujoco.Renderer(model, 64, 64)
    for ours, cam in (("agentview", "agentview"), ("wrist", "robot0_eye_in_hand")):
        renderer.update_scene(data, camera=cam)
        ref = renderer.render().astype(float)
        img = obs[ours].astype(float)
        err, err_flipped = np.abs(img - ref).mean(), np.abs(img[::-1] - ref).mean()
        assert err < 0.5 * err_flipped, (ours, err, err_flipped)
    del renderer


@pytest.mark.sim
def test_resets_are_reproducible_and_states_restore(env):
    env.set_rendering(False)
    try:
        a = np.array([0.3, -0.2, -0.1, 0.0, 0.1, 0.0, 1.0])
        env.reset(3)
        s0 = env.get_sim_state()
        for _ in range(5):
            env.step(a)
        s5 = env.get_sim_state()
        env.reset(7)
        env.reset(3)
        np.testing.assert_array_equal(env.get_sim_state(), s0)
        for _ in range(5):
            env.step(a)
        np.testing.assert_array_equal(env.get_sim_state(), s5)  # deterministic physics
        obs = env.set_sim_state(s0)
        np.testing.assert_array_equal(env.get_sim_state(), s0)
        assert "agentview" not in obs  # rendering off: no images
        with pytest.raises(ValueError, match="shape"):
            env.set_sim_state(s0[:-1])
    finally:
        env.set_rendering(True)
    assert "agentview" in env.reset(0)


@pytest.mark.sim
def test_sampled_scenes_are_reproducible_and_new(env):
    env.set_rendering(False)
    try:
        env.reset(1000)
        a = env.get_sim_state()
        env.reset(1001)
        b = env.get_sim_state()
        env.reset(5)
        fixed = env.get_sim_state()
        env.reset(1000)
        np.testing.assert_array_equal(env.get_sim_state(), a)
        nq = env.sim.model.nq
        assert np.abs(a[1:1 + nq] - b[1:1 + nq]).max() > 1e-3  # another placement
        assert np.abs(a[1:1 + nq] - fixed[1:1 + nq]).max() > 1e-3  # not a LIBERO init state
        for bad in (env.n_init_states, 999, -1):
            with pytest.raises(IndexError, match="sampled scenes"):
                env.reset(bad)
    finally:
        env.set_rendering(True)


@pytest.mark.sim
def test_128_px_works():
    with LiberoEnv("libero_object", TASK, image_size=128, cameras=True, settle_steps=2) as e:
        obs = e.reset(1)
        obs, _, _ = e.step(np.zeros(7))
        assert obs["agentview"].shape == (128, 128, 3) and obs["wrist"].shape == (128, 128, 3)
    with pytest.raises(ValueError, match="cameras=False"):
        LiberoEnv("libero_object", TASK, cameras=False).set_rendering(True)


@pytest.mark.sim
def test_long_horizon_goal_progress_gives_partial_credit():
    from robossm_ros.sim import suites

    task = "LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket"
    with LiberoEnv("libero_long", task, cameras=False, settle_steps=5) as e:
        assert e.max_steps == 520
        e.reset(0)
        preds = e.goal_predicates()
        assert [p[:2] for p in preds] == [("in", "alphabet_soup_1"), ("in", "tomato_sauce_1")]
        progress = e.goal_progress()
        assert progress == [False, False]
        assert suites.episode_score(progress, suites.get_suite("libero_long").partial_credit) == 0.0
        # move the soup into the basket region by hand: half the credit, no success yet
        raw = e.raw
        soup_joint = raw.get_object("alphabet_soup_1").joints[-1]
        basket = e.privileged()["sites"]["basket_1_contain_region"]["pos"]
        qpos = e.sim.data.get_joint_qpos(soup_joint).copy()
        qpos[:3] = basket + [0.0, 0.0, 0.02]
        e.sim.data.set_joint_qpos(soup_joint, qpos)
        e.sim.forward()
        assert e.goal_progress() == [True, False] and not e.check_success()
        assert suites.episode_score(e.goal_progress(), True) == 0.5
