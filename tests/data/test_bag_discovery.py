"""Many bags: paths, directories and globs; bad bags skipped or reported; symlink loops."""
from __future__ import annotations

import dataclasses
import shutil
import warnings

import pytest

from robossm_ros.data.bag_discovery import bag_task, find_bags, iter_episodes, read_episodes
from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.episode import EpisodeInfo
from tests.data.bag_helpers import assert_same, random_episode


def test_a_symlink_loop_is_searched_once(tmp_path, bag):
    """A directory linking back up the tree used to make find_bags recurse for ever (issue 12)."""
    root = tmp_path / "root"
    (root / "task").mkdir(parents=True)
    shutil.copytree(bag, root / "task" / "demo_000")
    (root / "task" / "loop").symlink_to(root)  # task/loop -> root -> task -> loop -> ...
    (root / "self").symlink_to(root / "self")  # a link to itself (ELOOP)
    (root / "again").symlink_to(root / "task" / "demo_000")  # a second link to a bag already found
    assert find_bags(root) == [root / "again"] or find_bags(root) == [root / "task" / "demo_000"]
    assert len(find_bags([root / "task"])) == 1
    with pytest.raises(BagError, match="no rosbag2 bags found"):
        (tmp_path / "only_loop").mkdir()
        (tmp_path / "only_loop" / "l").symlink_to(tmp_path / "only_loop")
        find_bags(tmp_path / "only_loop")


def test_directory_with_one_bad_bag(tmp_path):
    root = tmp_path / "demos"
    eps = [random_episode(steps=4, size=8, seed=s) for s in range(3)]
    for i, ep in enumerate(eps):
        write_episode(root / "task_a" / f"demo_{i:03d}", ep)
    bad = write_episode(root / "task_b" / "demo_000", random_episode(steps=4, size=8, seed=9))
    data = (bad / "demo_000.mcap").read_bytes()
    (bad / "demo_000.mcap").write_bytes(data[:100])
    (root / "task_a" / ".demo_009.tmp-abc").mkdir()  # an in-progress write: invisible
    (root / "README.md").write_text("not a bag")

    with pytest.raises(BagError, match=str(bad)):
        read_episodes(root)
    with pytest.warns(UserWarning, match=f"skipping bad bag {bad}"):
        got = read_episodes(root, skip_bad=True)
    assert len(got) == 3 and got.paths == [root / "task_a" / f"demo_{i:03d}" for i in range(3)]
    for a, b in zip(eps, got):
        assert_same(a, b)
    assert [p for p, _ in got.skipped] == [bad] and "truncated or corrupt" in got.skipped[0][1]

    skipped = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pairs = list(iter_episodes([str(root / "task_*")], skip_bad=True, skipped=skipped))
    assert [p.name for p, _ in pairs] == ["demo_000", "demo_001", "demo_002"] and len(skipped) == 1
    assert find_bags([root / "task_b" / "demo_000", str(root / "task_a" / "demo_00[01]")]) == [
        root / "task_a" / "demo_000", root / "task_a" / "demo_001", root / "task_b" / "demo_000"]
    with pytest.raises(BagError, match="no file or directory matches"):
        find_bags(str(root / "nothing_*"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no rosbag2 bags found"):
        read_episodes(tmp_path / "empty")
    with pytest.raises(BagError, match="no bag could be read"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_episodes(root / "task_b", skip_bad=True)



def test_a_bag_without_a_task_is_of_the_task_its_folder_names(tmp_path):
    from robossm_ros.eval.runner import bags_by_task
    from robossm_ros.train.cache import build_cache

    ep = random_episode(steps=4, size=32)
    ep.info = dataclasses.replace(ep.info, task="")  # a bag recorded elsewhere names no task
    bag = write_episode(tmp_path / "bags" / "pick_up_the_milk" / "demo_000", ep)
    assert bag_task(bag, None) == bag_task(bag, ep.info) == "pick_up_the_milk"
    assert bag_task(bag, EpisodeInfo(task="recorded")) == "recorded"
    # the evaluation's task index and the training cache follow the same rule
    assert list(bags_by_task(tmp_path / "bags")) == ["pick_up_the_milk"]
    assert build_cache([tmp_path / "bags"], tmp_path / "cache", 32, quiet=True).episodes[0].task == "pick_up_the_milk"
