"""Scripted experts: the servo maths and grasp planning offline, one real episode in LIBERO."""
import numpy as np
import pytest

from robossm_ros.sim.experts import base, geometry, pick_place, scene
from robossm_ros.sim.experts.registry import expert_for


def test_rotvec_inverts_rodrigues():
    rng = np.random.default_rng(0)
    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0.0, np.pi - 1e-3)
        np.testing.assert_allclose(base.rotvec(base.rot_axis(axis, angle)), axis * angle, atol=1e-7)
    v = base.rotvec(base.rot_axis([0, 0, 1.0], np.pi))  # the 180 deg branch
    assert abs(abs(v[2]) - np.pi) < 1e-6


def test_yaw_folding_and_closing_axis():
    # closing along world y is the start pose (yaw 0); along x needs a quarter turn
    assert base.yaw_for_closing(np.pi / 2) == pytest.approx(0.0)
    assert abs(base.yaw_for_closing(0.0)) == pytest.approx(np.pi / 2)
    for angle in np.linspace(-3, 3, 13):
        yaw = base.yaw_for_closing(angle)
        assert -np.pi / 2 <= yaw < np.pi / 2
        u = base.closing_axis(yaw)
        assert abs(abs(u[:2] @ [np.cos(angle), np.sin(angle)]) - 1) < 1e-9  # parallel


def test_servo_moves_towards_target_within_limits():
    priv = {"eef_pos": np.zeros(3), "eef_mat": base.R_DOWN.copy()}
    a = base.servo(priv, np.array([0.0, 0.0, -1.0]), base.R_DOWN, 1.0, speed=0.5)
    assert a.shape == (7,) and np.all(np.abs(a) <= 1)
    np.testing.assert_allclose(a[:3], [0, 0, -0.5])
    np.testing.assert_allclose(a[3:6], 0, atol=1e-12)
    a = base.servo(priv, np.zeros(3), base.hand_rotation(0.2), -1.0)
    assert a[5] > 0 and a[6] == -1.0  # positive yaw error -> positive rotation about z


def test_narrow_axis_of_a_box():
    # a 4 x 8 cm box, long side along x: narrowest across y (angle +-90 deg)
    pts = np.array([[x, y, z] for x in (-0.04, 0.04) for y in (-0.02, 0.02) for z in (0, 0.02)])
    angle, width, length = geometry.narrow_axis(pts)
    assert abs(abs(angle) - np.pi / 2) < 1e-6
    assert width == pytest.approx(0.04) and length == pytest.approx(0.08)


def test_hand_collision_model():
    tall = np.array([[0.0, 0.09, z] for z in (0.0, 0.15)])  # a post 9 cm along world y
    # yaw 0 closes along y: the 20 cm palm reaches the post; a quarter turn clears it
    assert scene.hand_collisions(tall, np.zeros(2), 0.02, 0.0) > 0
    assert scene.hand_collisions(tall, np.zeros(2), 0.02, np.pi / 2 - 1e-9) == 0
    low = np.array([[0.0, 0.09, 0.02]])  # low enough to pass under the palm
    assert scene.hand_collisions(low, np.zeros(2), 0.02, 0.0) == 0
    assert scene.path_top(tall, np.array([0.0, -0.5]), np.array([0.0, 0.5])) == 0.15
    assert scene.path_top(tall, np.array([0.5, -0.5]), np.array([0.5, 0.5]), default=-1) == -1


class _FakeEnv:
    task_name = "fake"

    def __init__(self, goal):
        self._goal = goal

    def goal_predicates(self):
        return self._goal


def test_registry_picks_by_goal_and_rejects_unknown():
    from robossm_ros.sim.experts.drawer import DrawerExpert
    from robossm_ros.sim.experts.sequence import GoalSequence

    one = expert_for(_FakeEnv([("in", "a_1", "basket_1_contain_region")]))
    assert one.func is pick_place.PickPlace and one.keywords == {
        "obj": "a_1", "target": "basket_1_contain_region"}
    two = expert_for(_FakeEnv([("close", "cab_1_top_region"), ("in", "b_1", "cab_1_top_region")]))
    assert two.func is GoalSequence
    (f1, p1), (f2, p2) = two.keywords["steps"]
    assert f1.func is DrawerExpert and f1.keywords == {"site": "cab_1_top_region", "goal": "close"}
    assert f2.func is pick_place.PickPlace and p2 == ("in", "b_1", "cab_1_top_region")
    with pytest.raises(LookupError, match="turnon"):
        expert_for(_FakeEnv([("turnon", "stove_1")]))


@pytest.fixture(scope="module")
def object_env():
    from robossm_ros.sim.libero_env import LiberoEnv

    env = LiberoEnv("libero_object", "pick_up_the_alphabet_soup_and_place_it_in_the_basket",
                    cameras=False)
    yield env
    env.close()


@pytest.mark.sim
def test_hand_constants_match_the_panda_model(object_env):
    """The grasp planner's hand box must cover the real finger / hand collision geoms."""
    import mujoco

    obs = object_env.reset(0)
    m, d = object_env.sim.model._model, object_env.sim.data._data
    e, r = obs["privileged"]["eef_pos"], obs["privileged"]["eef_mat"]
    for body, half_span, half_depth, top in (
            ("gripper0_leftfinger", scene.FINGER_HALF_SPAN, scene.FINGER_HALF_DEPTH, None),
            ("gripper0_right_gripper", scene.PALM_HALF_SPAN, scene.PALM_HALF_DEPTH,
             scene.PALM_ABOVE_SITE)):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
        pts = np.concatenate([geometry.geom_points(m, d, g)
                              for g in geometry.collision_geoms(m, [b])])
        local = (pts - e) @ r  # hand frame: x = closing axis, z = approach (down)
        assert np.abs(local[:, 0]).max() <= half_span + 1e-3
        assert np.abs(local[:, 1]).max() <= half_depth + 1e-3
        if top is not None:
            assert -local[:, 2].max() >= top - 1e-3  # palm starts at least this far above
        else:
            assert local[:, 2].max() <= scene.TIP_BELOW_SITE + 1e-3


@pytest.mark.sim
def test_expert_solves_a_libero_object_task(object_env):
    rollout = base.run_expert(object_env, expert_for(object_env), 0, np.random.default_rng(0))
    assert rollout.success and rollout.goal_progress == [True]
    assert object_env.check_success()
    assert 60 < rollout.steps < object_env.max_steps
    assert rollout.actions.shape == (rollout.steps, 7) and np.all(np.abs(rollout.actions) <= 1)
    # another seed gives a different (still successful) demonstration
    other = base.run_expert(object_env, expert_for(object_env), 0, np.random.default_rng(1))
    assert other.success and (other.steps != rollout.steps
                              or not np.allclose(other.actions, rollout.actions))


@pytest.mark.sim
def test_a_hand_that_never_closes_is_told_to_close_then_to_try_again(object_env):
    """When a policy drives (robossm dagger) and keeps the gripper open at the grasp pose, the expert's label
    stays "close" for CLOSE_WAIT steps, then it backs off upwards, open, and approaches again."""
    expert = expert_for(object_env)(object_env, np.random.default_rng(0))
    obs = object_env.reset(0)
    labels = []
    for _ in range(object_env.max_steps):
        a = expert.act(obs)
        labels.append(a)
        executed = a.copy()
        executed[6] = base.GRIPPER_OPEN  # the gripper never closes
        obs, _, _ = object_env.step(executed)
        if expert.attempts > 1:
            break
    g = np.array([a[6] for a in labels])
    first = int(np.argmax(g > 0))
    run = int(np.argmax(g[first:] < 0))
    assert g[first] > 0 and run == pick_place.CLOSE_WAIT
    assert labels[first + run][2] > 0 and expert.attempts == 2  # up and open, then a new approach


@pytest.mark.sim
def test_an_object_already_in_the_hand_is_carried_not_let_go(object_env):
    """An expert that starts (or is still approaching) when the object is already held - a policy made the
    grasp (robossm dagger) - goes on from the lift: its labels keep the gripper closed."""
    expert = expert_for(object_env)(object_env, np.random.default_rng(0))
    obs = object_env.reset(0)
    while not (expert.current is not None and expert.current.name == "carry"):
        obs, _, _ = object_env.step(expert.act(obs))
    fresh = expert_for(object_env)(object_env, np.random.default_rng(1))
    labels = [fresh.act(obs)]
    assert fresh.current.name in ("lift", "carry")
    for _ in range(20):
        obs, _, _ = object_env.step(labels[-1])
        labels.append(fresh.act(obs))
    assert all(a[6] == base.GRIPPER_CLOSE for a in labels) and fresh.held()


@pytest.mark.sim
def test_book_goes_square_into_the_narrow_right_compartment():
    """The 11 cm book nearly fills the caddy's right compartment (12.5 x 12.9 cm between the
    walls): the tight placement finds the walls, centres the book between them and lowers it
    without catching a wall top (init 0 failed that way before)."""
    from robossm_ros.sim.demos import attempt_rng
    from robossm_ros.sim.libero_env import LiberoEnv

    task = "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_right_compartment_of_the_caddy"
    env = LiberoEnv("study", task, cameras=False)
    try:
        env.reset(0)
        site = "desk_caddy_1_right_contain_region"
        center, half = scene.region_box(env, site)
        floor = scene.container_floor(env, "desk_caddy_1", center, half)
        icenter, ihalf = scene.compartment_interior(env, "desk_caddy_1", center, half, floor)
        assert np.all(np.abs(ihalf - half[:2]) < 0.005)
        assert 0.003 < np.linalg.norm(icenter - center[:2]) < 0.012  # the region sits off-centre
        rollout = base.run_expert(env, expert_for(env), 0, attempt_rng(0, task, 0))
        assert rollout.success
    finally:
        env.close()


@pytest.mark.sim
def test_a_can_in_the_basket_is_placed_as_usual(object_env):
    """The basket has walls all round too, but a soup can leaves plenty of play in it: no tight
    placement (the usual jittered spot and grasp yaw)."""
    object_env.reset(0)
    expert = pick_place.PickPlace(object_env, np.random.default_rng(0))
    expert.shape = scene.object_shape(object_env, expert.obj)
    center, half, parent, floor = expert._target_geometry()
    assert scene.compartment_interior(object_env, parent, center, half, floor) is not None
    assert expert._tight_placement(0.0, center, half, parent, floor) is None
