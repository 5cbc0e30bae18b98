"""The one rule for duplicated names (data/contract.py: duplicate_names_problem), and the bag reader applying it:
a JointState naming a joint it reads twice, an object_poses TFMessage naming an object twice, is refused with
one line naming the bag, the topic, the message (and the step that reads it) and the name."""
from __future__ import annotations

import numpy as np
import pytest

from robossm_ros.data import bag_write
from robossm_ros.data.bag_format import typestore
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.contract import OBJECT_POSES_TYPE, TopicMap, duplicate_names_problem, duplicates, load_contract

from .bag_helpers import demo_streams, expect_bag_error, make_msg, random_episode, write_raw_bag


def test_duplicates_lists_each_repeated_name_with_its_entries():
    assert duplicates(["a", "b", "c"]) == {}
    assert duplicates(["a", "b", "a", "c", "b", "a"]) == {"a": [0, 2, 5], "b": [1, 4]}
    assert duplicates(["x", "a", "x", "a"], among=["a"]) == {"a": [1, 3]}  # only the names read


def test_the_rule_refuses_any_name_read_twice_in_one_line():
    names = ["j1", "j2", "j3", "j2"]
    line = duplicate_names_problem(names, among=["j1", "j2", "j3"])
    assert line == ("field 'name' lists 'j2' twice (entries 1 and 3); each may be listed once (which copy is "
                    "meant cannot be known)")
    assert duplicate_names_problem(["j1", "extra", "j2", "extra"], among=["j1", "j2"]) is None  # an ignored joint
    assert duplicate_names_problem(["j1", "j2"], among=["j1", "j2"]) is None
    three = duplicate_names_problem(["a", "a", "b", "a", "b"], field_name="child_frame_id")
    assert three.startswith("field 'child_frame_id' lists 'a' 3 times (entries 0, 1 and 3), 'b' twice (entries "
                            "2 and 4)") and "\n" not in three


def test_a_topic_map_naming_a_joint_twice_says_which():
    names = list(load_contract().joint_names)
    names[3] = names[0]
    with pytest.raises(ValueError, match=r"9 distinct names, .*\['robot0_joint1'\] listed more than once"):
        TopicMap(joint_names=names)


def _with_duplicate(streams: dict, role: str, step: int, entry: int, value: float) -> None:
    """Message ``step`` of ``role`` names its ``entry``-th name once more, at the end, with ``value``."""
    topic = TopicMap().resolve(role)
    ns, m = streams[topic][1][step]
    names = list(m.name) + [m.name[entry]]
    streams[topic][1][step] = (ns, make_msg("js", ns, names=names, values=list(m.position) + [value]))


@pytest.mark.parametrize("role, entry, name", [("joint_states", 1, "robot0_joint2"), ("action", 6, "gripper")])
def test_a_bag_naming_a_joint_twice_is_refused_naming_bag_topic_step_and_joint(tmp_path, role, entry, name):
    """Before the rule the reader took the first copy and the node the last; now both refuse."""
    ep = random_episode(steps=6, size=16, seed=1)
    streams = demo_streams(ep, with_info=True)  # demo_info: exact pairing, message k is step k
    _with_duplicate(streams, role, step=3, entry=entry, value=0.5)
    bag = write_raw_bag(tmp_path / "dup", streams)
    err = expect_bag_error(bag, f"field 'name' lists {name!r} twice")
    assert f"topic '/{role}' ({role}) message 3 (step 3):" in str(err) and "\n" not in str(err)


def test_equal_copies_are_refused_too(tmp_path):
    ep = random_episode(steps=5, size=16, seed=2)
    streams = demo_streams(ep, with_info=True)
    _with_duplicate(streams, "joint_states", step=0, entry=8, value=float(ep.gripper[0, 1]))
    expect_bag_error(write_raw_bag(tmp_path / "dup", streams), "'robot0_finger_joint2' twice (entries 8 and 9)")


def test_a_foreign_bag_with_robot_names_and_extra_joints(tmp_path):
    """Nearest pairing, the robot's names (TopicMap.joint_names) and a joint the reader ignores: that one may
    repeat; a mapped one may not, and the line names the step that reads the message."""
    robot = tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1", "panda_finger_joint2")
    topics = TopicMap(joint_names=robot)
    ep = random_episode(steps=6, size=16, seed=3)
    streams = demo_streams(ep)  # no demo_info: nearest pairing
    topic = topics.resolve("joint_states")
    for k, (ns, m) in enumerate(streams[topic][1]):
        streams[topic][1][k] = (ns, make_msg("js", ns, names=robot + ("torso", "torso"),
                                             values=list(m.position) + [0.1, 0.2]))
    ok = write_raw_bag(tmp_path / "extra_twice", streams)
    assert np.array_equal(read_episode(ok, topics=topics).joint_pos, ep.joint_pos)
    ns, m = streams[topic][1][4]
    streams[topic][1][4] = (ns, make_msg("js", ns, names=list(m.name) + ["panda_joint5"],
                                         values=list(m.position) + [9.0]))
    bad = write_raw_bag(tmp_path / "mapped_twice", streams)
    err = expect_bag_error(bad, "field 'name' lists 'panda_joint5' twice (entries 4 and 11)", topics=topics)
    assert "message 4 (step 4)" in str(err)


@pytest.mark.parametrize("message", [0, 3])
def test_object_poses_naming_an_object_twice_is_refused_naming_it(tmp_path, message):
    ep = random_episode(steps=6, size=16, seed=4)
    names = ("bowl_1", "basket_1", "plate_1")
    rng = np.random.default_rng(0)
    poses = np.concatenate([rng.normal(size=(len(ep), 3, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (len(ep), 3, 1))], -1)
    msgs = []
    for k, ns in enumerate(ep.stamps_ns.tolist()):
        these = ("bowl_1", "plate_1", "plate_1") if k == message else names
        msgs.append((ns, bag_write._object_poses_msg(typestore(), ns, "world", these, poses[k])))
    streams = demo_streams(ep, with_info=True)
    streams["/object_poses"] = (OBJECT_POSES_TYPE, msgs)
    bag = write_raw_bag(tmp_path / "dup_poses", streams)
    err = expect_bag_error(bag, f"(object_poses) message {message}: field 'transforms[].child_frame_id' lists "
                                f"'plate_1' twice (entries 1 and 2)")
    assert "\n" not in str(err)
