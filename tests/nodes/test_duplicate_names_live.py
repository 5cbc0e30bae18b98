"""The duplicated-names rule on the live side (message classes only: no rclpy context, no DDS): a JointState
naming a joint the node reads twice is refused as the bag reader refuses it (it used to take the last copy),
and the node's inputs and action may not share a topic."""
from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from robossm_ros.nodes import convert
from robossm_ros.nodes.convert import ConversionError
from robossm_ros.nodes.policy_inputs import PolicyInputs

PANDA = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]


def test_a_joint_named_twice_is_refused_naming_topic_and_joint():
    names = list(convert.wire_contract().joint_names)
    vals = [0.1 * i for i in range(9)]
    msg = JointState(name=names + [names[1]], position=vals + [0.7])  # the second copy differs
    with pytest.raises(ConversionError, match=r"^joint_states: field 'name' lists 'robot0_joint2' twice \(entries "
                                              r"1 and 9\); each may be listed once"):
        convert.joint_state_to_arrays(msg, "joint_states")
    same = JointState(name=names + [names[1]], position=vals + [vals[1]])  # equal copies: one rule, no exception
    with pytest.raises(ConversionError, match="'robot0_joint2' twice"):
        convert.joint_state_to_arrays(same, "joint_states")


def test_the_robot_s_names_follow_the_same_rule_and_other_joints_may_repeat():
    vals = list(np.arange(9) * 0.1)
    extra = JointState(name=["head_pan"] + PANDA + ["head_pan"], position=[1.0] + vals + [2.0])
    jp, gr = convert.joint_state_to_arrays(extra, "/robot/joint_states", tuple(PANDA))  # ignored: not checked
    assert np.array_equal(np.concatenate([jp, gr]), vals)
    twice = JointState(name=PANDA[:5] + ["panda_finger_joint1"] + PANDA[5:], position=vals[:5] + [0.5] + vals[5:])
    with pytest.raises(ConversionError, match=r"'panda_finger_joint1' twice \(entries 5 and 8\)"):
        convert.joint_state_to_arrays(twice, "/robot/joint_states", tuple(PANDA))


def test_an_action_component_named_twice_is_refused():
    a = convert.action_to_msg(np.zeros(7), 5)
    dup = JointState(name=list(a.name) + ["dz"], position=list(a.position) + [0.9])
    with pytest.raises(ConversionError, match=r"^action: field 'name' lists 'dz' twice \(entries 2 and 7\)"):
        convert.msg_to_action(dup, "action")


def test_the_mapping_naming_one_robot_joint_twice_is_refused():
    with pytest.raises(ValueError, match=r"proprio_joint_names: \['panda_joint2'\] given twice"):
        convert.proprio_joint_names(PANDA[:3] + ["panda_joint2"] + PANDA[4:])


class _Node:
    """What PolicyInputs.subscribe uses of a node; topic names resolved under the root namespace with
    ``remaps`` (relative name -> absolute), as ``-r`` rules do."""

    def __init__(self, remaps: dict[str, str], transport: str = "raw"):
        self.remaps, self.transport, self.subs = remaps, transport, []

    def params(self, name):
        return {"agentview.transport": self.transport, "wrist.transport": self.transport}.get(name, "best_effort")

    def resolve_topic_name(self, topic: str) -> str:
        return self.remaps.get(topic, "/" + topic)

    def create_subscription(self, msg_type, topic, callback, qos):
        self.subs.append(topic)
        return SimpleNamespace(topic=topic)


@pytest.mark.parametrize("remaps, says", [
    ({"camera/wrist/image_raw": "/camera/agentview/image_raw"},
     "topics: agentview and wrist are both '/camera/agentview/image_raw' (as remapped)"),
    ({"camera/agentview/image_raw": "/cam", "camera/wrist/image_raw": "/cam"},
     "topics: agentview and wrist are both '/cam'"),
    ({"joint_states": "/action"}, "topics: joint_states and action are both '/action'"),
])
def test_two_inputs_on_one_topic_are_refused_before_any_subscription(remaps, says):
    node = _Node(remaps)
    with pytest.raises(ValueError, match="^" + re.escape(says)) as exc:
        PolicyInputs(node).subscribe()
    assert "\n" not in str(exc.value) and node.subs == []


def test_distinct_topics_are_subscribed():
    node = _Node({"camera/agentview/image_raw/compressed": "/robot/front/compressed"}, transport="compressed")
    PolicyInputs(node).subscribe()
    assert node.subs == ["camera/agentview/image_raw/compressed", "camera/wrist/image_raw/compressed",
                         "joint_states", "episode"]
