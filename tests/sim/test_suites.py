"""suites.yaml: exact LIBERO task names, the paper's split sizes, disjoint train/test, errors."""
import pytest
import yaml

from robossm_ros.sim import suites

EXPECTED = {  # suite: (benchmark, max_steps, n_train, n_test)
    "libero_object": ("libero_object", 280, 8, 2),
    "libero_object_ambiguous": ("libero_object", 280, 39, 2),
    "libero_object_layouts": ("libero_object", 280, 195, 2),
    "kitchen": ("libero_90", 400, 8, 2),
    "study": ("libero_90", 400, 8, 2),
    "living_room": ("libero_90", 400, 14, 2),
    "libero_long": ("libero_10", 520, 0, 3),
}


def test_suites_have_the_papers_split_sizes():
    loaded = suites.load_suites()
    assert set(loaded) == set(EXPECTED)
    for name, (bench, steps, n_train, n_test) in EXPECTED.items():
        s = loaded[name]
        got = (s.benchmark, s.max_steps, len(s.train), len(s.test))
        assert got == (bench, steps, n_train, n_test)
        assert suites.benchmark_name(name) == bench
        assert suites.max_steps(name) == steps


def test_test_tasks_are_disjoint_from_training_and_explained():
    loaded = suites.load_suites()
    for s in loaded.values():
        train = set(s.train) | (set(loaded[s.train_suite].train) if s.train_suite else set())
        assert not train & set(s.test_tasks), s.name
        for t in s.test:
            assert len(t.why) > 20, (s.name, t.task)
        assert s.tasks("all") == list(s.train) + list(s.test_tasks)


def test_scene_types_match_suite():
    loaded = suites.load_suites()
    assert all(t.startswith("KITCHEN_") for t in loaded["kitchen"].tasks())
    assert all("drawer" in t or "microwave" in t for t in loaded["kitchen"].tasks())
    assert all(t.startswith("STUDY_") for t in loaded["study"].tasks())
    assert all(t.startswith("LIVING_ROOM_") for t in loaded["living_room"].tasks())
    long = loaded["libero_long"]
    assert long.partial_credit and long.train_suite == "living_room"
    assert all(t.startswith("LIVING_ROOM_") and "put_both" in t and t.endswith("basket")
               for t in long.tasks())


def test_lookup_errors_name_what_exists():
    with pytest.raises(KeyError, match="known suites"):
        suites.get_suite("libero_spacial")
    with pytest.raises(KeyError, match="LIBERO benchmarks"):
        suites.benchmark_name("nope")
    with pytest.raises(ValueError, match="split"):
        suites.list_tasks("libero_object", "validation")
    # a LIBERO benchmark name works where a suite is expected
    assert suites.benchmark_name("libero_90") == "libero_90"
    assert suites.max_steps("libero_goal") == 300


def _doc(**suite_over):
    s = {"benchmark": "libero_object", "max_steps": 280, "train": ["a", "b"],
         "test": [{"task": "c", "why": "never seen"}]}
    s.update(suite_over)
    return {"version": 1, "suites": {"x": s}}


@pytest.mark.parametrize("doc, match", [
    ({"suites": {}}, "version"),
    (_doc(test=[{"task": "a", "why": "overlaps training"}]), "more than once"),
    (_doc(test=[{"task": "c"}]), "why"),
    (_doc(test=[]), "non-empty"),
    (_doc(max_steps=0), "max_steps"),
    (_doc(benchmark="libero_100"), "benchmark"),
    (_doc(train=[], train_suite="missing"), "unknown suite"),
    (_doc(train=[]), "no train tasks"),
    (_doc(color="red"), "unknown fields"),
    (_doc(layouts=-1), "layouts.*expected an int"),
    (_doc(layouts=True), "layouts.*expected an int"),
    (_doc(layouts=2), "layouts.*'a' is not a LIBERO-Object style"),
    (_doc(layouts=1, train=["OBJECT_SCENE_MILK_LAYOUT2_pick_up_the_butter_and_place_it_in_the_basket"]),
     "is a layout already"),
])
def test_malformed_yaml_gives_a_clear_error(tmp_path, doc, match):
    p = tmp_path / "suites.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=match) as exc:
        suites.load_suites(p)
    assert str(p) in str(exc.value)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(FileNotFoundError):
        suites.load_suites(tmp_path / "none.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("suites: [unclosed\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        suites.load_suites(p)


def test_partial_credit_scoring():
    assert suites.episode_score([True, False], partial_credit=True) == 0.5
    assert suites.episode_score([True, True], partial_credit=True) == 1.0
    assert suites.episode_score([True, False], partial_credit=False) == 0.0
    assert suites.episode_score([True], partial_credit=False) == 1.0
    with pytest.raises(ValueError):
        suites.episode_score([], partial_credit=True)


def test_episode_score_as_the_rollouts_apply_it():
    """Both evaluations pass LIBERO's own success check: it is the score without partial credit."""
    assert suites.episode_score([True, False], partial_credit=True, success=False) == 0.5
    assert suites.episode_score([], partial_credit=False, success=True) == 1.0
    assert suites.episode_score([], partial_credit=True, success=False) == 0.0
    assert suites.uses_partial_credit("libero_long") and not suites.uses_partial_credit("libero_object")
    assert not suites.uses_partial_credit("libero_90")  # a LIBERO benchmark name, no project suite


@pytest.mark.sim
def test_every_task_exists_in_libero():
    suites.validate_against_libero()
    bad = {n: s for n, s in suites.load_suites().items()}
    bad["kitchen"] = suites.Suite("kitchen", "libero_90", 400, ("KITCHEN_SCENE1_fly_away",),
                                  (suites.HeldOutTask("KITCHEN_SCENE7_open_the_microwave", "x"),))
    with pytest.raises(ValueError, match="KITCHEN_SCENE1_fly_away"):
        suites.validate_against_libero(bad)
