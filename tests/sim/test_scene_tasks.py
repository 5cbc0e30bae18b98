"""Scene tasks: new LIBERO tasks from an existing scene with another item as the goal."""
import re
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.sim import scene_tasks as st
from robossm_ros.sim import suites

AMBIGUOUS = "libero_object_ambiguous"
LAYOUTS = "libero_object_layouts"
TEST_TARGETS = ("cream_cheese", "tomato_sauce")


def _libero_bddl(task: str) -> str:
    from libero.libero import get_libero_path

    return (Path(get_libero_path("bddl_files")) / "libero_object" / f"{task}.bddl").read_text()


def test_names_round_trip_and_the_scene_target_keeps_its_libero_name():
    base = "pick_up_the_ketchup_and_place_it_in_the_basket"
    assert st.scene_task_name(base, "ketchup") == base
    name = st.scene_task_name(base, "bbq_sauce")
    assert name == "OBJECT_SCENE_KETCHUP_pick_up_the_bbq_sauce_and_place_it_in_the_basket"
    t = st.parse_scene_task(name)
    assert (t.base_task, t.target) == (base, "bbq_sauce_1")
    assert t.language == "pick up the bbq sauce and place it in the basket"
    assert t.bddl_language == "Pick the bbq sauce and place it in the basket"
    assert st.parse_scene_task(base) is None
    with pytest.raises(ValueError, match="not a LIBERO-Object task name"):
        st.scene_task_name("KITCHEN_SCENE1_open_the_top_drawer_of_the_cabinet", "milk")


def test_layout_names_round_trip_and_every_task_of_a_layout_is_prefixed():
    base = "pick_up_the_ketchup_and_place_it_in_the_basket"
    own = st.scene_task_name(base, "ketchup", 3)
    assert own == "OBJECT_SCENE_KETCHUP_LAYOUT3_pick_up_the_ketchup_and_place_it_in_the_basket"
    t = st.parse_scene_task(st.scene_task_name(base, "bbq_sauce", 12))
    assert (t.base_task, t.target, t.layout) == (base, "bbq_sauce_1", 12)
    assert st.layout_of(t.name) == 12 and st.layout_of(base) == 0
    assert st.layout_of(st.scene_task_name(base, "milk")) == 0
    assert st.target_of(own) == "ketchup_1"
    for bad in (-1, 100, 1.0, True):
        with pytest.raises(ValueError, match="layout must be an int"):
            st.scene_task_name(base, "milk", bad)
    assert st.parse_scene_task("OBJECT_SCENE_KETCHUP_LAYOUT0_pick_up_the_milk_and_place_it_in_the_basket") is None


def test_layout_permutation_is_a_fixed_derangement_per_scene_and_layout():
    items = ["a_1", "b_1", "c_1", "d_1", "e_1", "f_1"]
    assert st.layout_permutation("milk", items, 0) == items
    perms = [st.layout_permutation("milk", items, k) for k in range(1, 9)]
    for perm in perms:
        assert sorted(perm) == items and all(p != i for p, i in zip(perm, items))
    assert perms == [st.layout_permutation("milk", items, k) for k in range(1, 9)]  # reproducible
    assert len({tuple(p) for p in perms}) == len(perms)  # layouts differ
    assert st.layout_permutation("ketchup", items, 1) != perms[0]  # and scenes
    with pytest.raises(ValueError, match="at least two items"):
        st.layout_permutation("milk", ["a_1"], 1)


def test_derive_a_layout_deals_the_items_to_each_others_regions():
    base = "pick_up_the_milk_and_place_it_in_the_basket"
    text = _libero_bddl(base)
    t = st.parse_scene_task(st.scene_task_name(base, "butter", 2))
    out = st.derive_bddl(text, t)
    before, after = (dict(st._init_placements(x)[2]) for x in (text, out))
    assert set(before) == set(after) and before["basket_1"] == after["basket_1"]
    items = [o for o in before if o != "basket_1"]
    assert sorted(after[o] for o in items) == sorted(before[o] for o in items)  # the same regions
    assert all(after[o] != before[o] for o in items)  # every item elsewhere
    # only the init facts, the goal, the object of interest and the language change
    changed = [(a, b) for a, b in zip(text.splitlines(), out.splitlines()) if a != b]
    assert len(text.splitlines()) == len(out.splitlines()) and len(changed) == 3 + len(items)
    # every task of a layout deals the scene the same way
    other = st.derive_bddl(text, st.parse_scene_task(st.scene_task_name(base, "milk", 2)))
    assert dict(st._init_placements(other)[2]) == after


def test_layouts_suite_is_the_ambiguous_tasks_then_four_layouts_of_each():
    amb, lay = suites.get_suite(AMBIGUOUS), suites.get_suite(LAYOUTS)
    assert lay.test_tasks == amb.test_tasks and lay.layouts == 4
    assert lay.train[:39] == amb.train
    for k in range(1, 5):
        block = lay.train[39 * k:39 * (k + 1)]
        assert [st.layout_of(n) for n in block] == [k] * 39
        assert [st.target_of(n) for n in block] == [st.target_of(n) for n in amb.train]
    assert not any(f"_the_{item}_" in n for n in lay.train for item in TEST_TARGETS)


def test_ambiguous_suite_is_every_non_test_item_of_every_training_scene():
    amb, obj = suites.get_suite(AMBIGUOUS), suites.get_suite("libero_object")
    assert amb.test_tasks == obj.test_tasks
    expected = [st.scene_task_name(base, item) for base in obj.train
                for item in st.scene_items(_libero_bddl(base), exclude=TEST_TARGETS)]
    assert list(amb.train) == expected and len(expected) == 39
    per_scene = {}
    for name in amb.train:
        t = st.parse_scene_task(name)
        per_scene.setdefault(t.base_task if t else name, []).append(name)
    assert set(per_scene) == set(obj.train)
    assert all(4 <= len(v) <= 6 for v in per_scene.values())
    # no test target and no test scene is trained on
    assert not any(f"_the_{item}_" in n for n in amb.train for item in TEST_TARGETS)


def test_shipped_bddl_files_are_what_derive_bddl_makes():
    shipped = sorted(p.stem for p in (st.BDDL_DIR / "libero_object").glob("*.bddl"))
    derived = [n for n in suites.get_suite(LAYOUTS).train if st.parse_scene_task(n)]
    assert shipped == sorted(derived)
    for name in derived:
        t = st.parse_scene_task(name)
        want = st.derive_bddl(_libero_bddl(t.base_task), t)
        assert st.bddl_path("libero_object", name).read_text() == want, name


def test_derive_keeps_the_scene_and_changes_only_goal_interest_and_language():
    base = "pick_up_the_milk_and_place_it_in_the_basket"
    text = _libero_bddl(base)
    t = st.parse_scene_task(st.scene_task_name(base, "butter"))
    out = st.derive_bddl(text, t)
    changed = [(a, b) for a, b in zip(text.splitlines(), out.splitlines()) if a != b]
    assert len(text.splitlines()) == len(out.splitlines()) and len(changed) == 3
    assert "(In butter_1 basket_1_contain_region)" in out and "(:language Pick the butter" in out
    assert st.bddl_objects(out) == st.bddl_objects(text)
    bad = st.SceneTask("x", base, "ketchup_1", "pick up the ketchup and place it in the basket")
    with pytest.raises(ValueError, match="ketchup_1.*not in the scene"):
        st.derive_bddl(text, bad)


@pytest.mark.sim
def test_libero_loads_a_scene_task_and_checks_its_own_goal():
    from robossm_ros.sim.libero_env import LiberoEnv

    name = "OBJECT_SCENE_MILK_pick_up_the_butter_and_place_it_in_the_basket"
    base = "pick_up_the_milk_and_place_it_in_the_basket"
    with LiberoEnv(AMBIGUOUS, name, cameras=False) as env, \
            LiberoEnv("libero_object", base, cameras=False) as ref:
        assert env.language == "pick up the butter and place it in the basket"
        assert env.goal_predicates() == [("in", "butter_1", "basket_1_contain_region")]
        assert np.array_equal(env.init_states, ref.init_states)
        env.reset(3), ref.reset(3)
        # the same scene: every object starts where the base task's init state puts it
        a, b = env.privileged()["objects"], ref.privileged()["objects"]
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_allclose(a[k]["pos"], b[k]["pos"], atol=1e-9)
        # LIBERO's own check: the butter placed in the basket is a success of this task only
        basket = a["basket_1"]["pos"]
        sim = env.sim
        jnt = env.raw.objects_dict["butter_1"].joints[0]
        addr = sim.model.get_joint_qpos_addr(jnt)
        qpos = sim.data.qpos.copy()
        qpos[addr[0]:addr[0] + 3] = basket + np.array([0, 0, 0.05])
        sim.data.qpos[:] = qpos
        sim.forward()
        for _ in range(20):
            sim.step()
        assert env.check_success()


@pytest.mark.sim
def test_a_layout_loads_has_only_sampled_scenes_and_puts_items_in_their_dealt_regions():
    from robossm_ros.sim.libero_env import SAMPLED_SCENE_BASE, LiberoEnv

    base = "pick_up_the_milk_and_place_it_in_the_basket"
    name = st.scene_task_name(base, "butter", 1)
    dealt = dict(st._init_placements(st.bddl_path("libero_object", name).read_text())[2])
    ranges = {}
    for region, body in re.findall(r"\((\w+)\s+\(:target floor\)\s+\(:ranges \(\s+\(([^)]*)\)", _libero_bddl(base)):
        ranges[f"floor_{region}"] = [float(v) for v in body.split()]
    with LiberoEnv(LAYOUTS, name, cameras=False) as env:
        assert env.n_init_states == 0 and env.goal_predicates() == [("in", "butter_1", "basket_1_contain_region")]
        with pytest.raises(IndexError, match="no LIBERO init states.*sampled"):
            env.reset(0)
        env.reset(SAMPLED_SCENE_BASE)
        objects = env.privileged()["objects"]
    for obj, region in dealt.items():
        if obj == "basket_1":
            continue
        x0, y0, x1, y1 = ranges[region]
        x, y = objects[obj]["pos"][:2]
        assert x0 - 0.01 <= x <= x1 + 0.01 and y0 - 0.01 <= y <= y1 + 0.01, (obj, region, (x, y))
