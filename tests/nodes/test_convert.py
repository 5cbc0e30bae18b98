"""Message <-> array conversion (message classes only: no rclpy context, no DDS)."""
import re

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState

from robossm_ros.nodes import convert
from robossm_ros.nodes.convert import ConversionError


def test_contract_is_read_from_msg_specs():
    c = convert.wire_contract()
    assert c.agentview_topic == "camera/agentview/image_raw"
    assert c.action_names == ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
    assert len(c.joint_names) == 9 and c.image_encoding == "rgb8"


@pytest.mark.parametrize("hw", [(64, 64), (128, 128), (3, 5)])
def test_image_round_trip_is_exact(hw):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(*hw, 3), dtype=np.uint8)
    msg = convert.array_to_image(img, 1_234_567_890_123, "cam")
    assert (msg.height, msg.width, msg.step, msg.encoding) == (hw[0], hw[1], 3 * hw[1], "rgb8")
    assert convert.stamp_to_ns(msg.header.stamp) == 1_234_567_890_123
    out = convert.image_to_array(msg, "cam", expect_hw=hw)
    assert out.dtype == np.uint8 and np.array_equal(out, img)


def test_image_with_row_padding_drops_padding():
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    rows = [np.concatenate([r.reshape(-1), np.array([255, 255], np.uint8)]) for r in img]
    msg = Image(height=2, width=3, encoding="rgb8", step=11, data=np.concatenate(rows).tobytes())
    assert np.array_equal(convert.image_to_array(msg, "t"), img)


@pytest.mark.parametrize("change, match", [
    (dict(encoding="bgr8"), r"cam/x: field 'encoding' must be 'rgb8', got 'bgr8'"),
    (dict(step=5), r"field 'step' must be >= 3\*width = 12"),
    (dict(data=bytes(7)), r"field 'data' must hold step\*height = 48 bytes, got 7"),
    (dict(height=0), r"must be > 0"),
])
def test_bad_image_names_topic_and_field(change, match):
    msg = convert.array_to_image(np.zeros((4, 4, 3), np.uint8), 0)
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(ConversionError, match=match):
        convert.image_to_array(msg, "cam/x")


def test_image_size_mismatch():
    msg = convert.array_to_image(np.zeros((4, 6, 3), np.uint8), 0)
    with pytest.raises(ConversionError, match=r"image size must be 8x8 \(HxW\), got 4x6"):
        convert.image_to_array(msg, "cam", expect_hw=(8, 8))


def test_joint_state_by_name_in_any_order_with_extra_joints():
    names = list(convert.wire_contract().joint_names)
    vals = np.arange(9, dtype=np.float64) * 0.1
    order = [8, 2, 0, 4, 1, 7, 3, 6, 5]
    msg = JointState(name=[names[i] for i in order] + ["head_pan"], position=[vals[i] for i in order] + [9.0])
    jp, gr = convert.joint_state_to_arrays(msg, "joint_states")
    assert np.array_equal(jp, vals[:7]) and np.array_equal(gr, vals[7:])
    back = convert.arrays_to_joint_state(jp, gr, 5)
    assert list(back.name) == names and np.array_equal(np.asarray(back.position), vals)


def test_bad_joint_states():
    names = list(convert.wire_contract().joint_names)
    with pytest.raises(ConversionError, match=r"joint_states: field 'name' lacks \['robot0_finger_joint2'\]"):
        convert.joint_state_to_arrays(JointState(name=names[:8], position=[0.0] * 8), "joint_states")
    with pytest.raises(ConversionError, match=r"one value per name \(9 names\), got 3"):
        convert.joint_state_to_arrays(JointState(name=names, position=[0.0] * 3), "joint_states")
    with pytest.raises(ConversionError, match=r"must be finite.*robot0_joint3"):
        convert.joint_state_to_arrays(JointState(name=names, position=[0.0, 0, float("nan")] + [0.0] * 6),
                                      "joint_states")


@pytest.mark.parametrize("value", [1e7, -1e30, 1e300])
def test_a_joint_value_a_bag_would_refuse_is_refused_live(value):
    """Issue 20: 1e7 or 1e30 on joint_states was answered although a bag refuses any value over 1e6: both
    apply MAX_ABS_VALUE (robossm_ros.data.episode), the one definition of the bound."""
    from robossm_ros.data.episode import MAX_ABS_VALUE

    names = list(convert.wire_contract().joint_names)
    vals = [0.0] * 9
    vals[8] = value
    says = f"joint_states: field 'position' must be at most {MAX_ABS_VALUE:g} in magnitude, got {{'robot0_finger_joint2'"
    with pytest.raises(ConversionError, match=re.escape(says)):
        convert.joint_state_to_arrays(JointState(name=names, position=vals), "joint_states")
    vals[8] = MAX_ABS_VALUE  # the bound itself is a value a bag may hold
    assert convert.joint_state_to_arrays(JointState(name=names, position=vals), "joint_states")[1][1] == MAX_ABS_VALUE


def test_action_round_trip_and_errors():
    a = np.array([0.1, -0.2, 0.3, 0.0, 1.0, -1.0, 0.5])
    msg = convert.action_to_msg(a, 42)
    assert list(msg.name) == list(convert.wire_contract().action_names)
    assert convert.stamp_to_ns(msg.header.stamp) == 42
    assert np.array_equal(convert.msg_to_action(msg, "action"), a)
    with pytest.raises(ValueError, match="7 finite values"):
        convert.action_to_msg(np.zeros(6), 0)
    with pytest.raises(ConversionError, match=r"action: field 'name' lacks \['gripper'\]"):
        convert.msg_to_action(JointState(name=list(msg.name)[:6], position=list(a[:6])), "action")


def test_stamps():
    assert convert.stamp_to_ns(convert.ns_to_stamp(3 * 10**9 + 7)) == 3 * 10**9 + 7
    with pytest.raises(ValueError):
        convert.ns_to_stamp(-1)


def test_episode_announcements_that_are_not_one_are_one_line_errors():
    info, key = convert.parse_episode_announcement('{"episode": 3, "first_stamp_ns": 50}')
    assert key == (3, 50) and info["episode"] == 3
    for bad, why in (("[" * 100000 + "]" * 100000, "at most 4096 characters"),
                     ("[" * 2000 + "]" * 2000, "RecursionError"), ("not json", "JSONDecodeError"),
                     ("[1, 2]", "TypeError"), ('{"mode": "lockstep"}', "KeyError"), ("7", "TypeError")):
        with pytest.raises(ValueError, match=why) as exc:
            convert.parse_episode_announcement(bad)
        assert len(str(exc.value)) < 250
