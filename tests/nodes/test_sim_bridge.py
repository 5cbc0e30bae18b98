"""sim_bridge_node (installed executable, real LIBERO): lockstep stepping, re-sending, realtime hold."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from robossm_ros.ros.launcher import Launcher

pytestmark = [pytest.mark.ros, pytest.mark.sim]


def test_bridge_lockstep_then_realtime(ros_install, tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from robossm_ros.nodes import convert

    from .rosutil import TestNode, wait_for

    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        bridge = launch.start("sim_bridge_node", params={
            "mode": "lockstep", "max_steps": 4, "autostart": False, "resend_s": 0.5, "image_size": 32})
        with TestNode(launch.domain_id) as t:
            latched = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            outcomes, starts, obs, images = [], [], [], []
            t.node.create_subscription(String, "episode_outcome", lambda m: outcomes.append(json.loads(m.data)), latched)
            t.node.create_subscription(String, "episode", lambda m: starts.append(json.loads(m.data)),
                                       QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                  durability=DurabilityPolicy.TRANSIENT_LOCAL))
            t.node.create_subscription(JointState, "joint_states", lambda m: obs.append(m), qos_profile_sensor_data)
            t.node.create_subscription(Image, "camera/agentview/image_raw", lambda m: images.append(m),
                                       qos_profile_sensor_data)
            pub = t.node.create_publisher(JointState, "action", 10)
            res = t.call(Trigger, "/sim_bridge_node/reset", timeout_s=180)
            assert res.success, res.message
            applied = []
            action = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0, -1.0])  # z out of range: the bridge clips
            # step 1: ignore the first observation until the bridge re-sends it (same stamp)
            wait_for(lambda: len(obs) >= 2, 30, "a re-sent observation")
            s0 = convert.stamp_to_ns(obs[0].header.stamp)
            assert convert.stamp_to_ns(obs[1].header.stamp) == s0
            img = convert.image_to_array(images[0], "agentview", expect_hw=(32, 32))
            assert img.shape == (32, 32, 3)
            pub.publish(convert.action_to_msg(action, s0 - 1))  # answers no observation: ignored
            answered = {s0}
            pub.publish(convert.action_to_msg(action, s0))
            applied.append(np.clip(action, -1, 1))
            while not outcomes:
                wait_for(lambda: outcomes or any(convert.stamp_to_ns(m.header.stamp) not in answered for m in obs),
                         30, "the next observation")
                for m in list(obs):
                    s = convert.stamp_to_ns(m.header.stamp)
                    if s not in answered:
                        answered.add(s)
                        pub.publish(convert.action_to_msg(action, s))
                        applied.append(np.clip(action, -1, 1))
            out = outcomes[0]
            assert (out["episode"], out["steps"], out["reason"], out["init_state"]) == (0, 4, "max_steps", 0)
            assert out["actions_sha256"] == hashlib.sha256(b"".join(a.tobytes() for a in applied[:4])).hexdigest()
            assert starts and starts[-1]["first_stamp_ns"] == s0 and starts[-1]["mode"] == "lockstep"

            # realtime: nobody answers, the arm holds still at the control rate
            req = SetParameters.Request(parameters=[Parameter("mode", value="realtime").to_parameter_msg(),
                                                    Parameter("init_state", value=3).to_parameter_msg()])
            assert t.call(SetParameters, "/sim_bridge_node/set_parameters", req).results[0].successful
            bad = SetParameters.Request(parameters=[Parameter("mode", value="fast").to_parameter_msg()])
            r = t.call(SetParameters, "/sim_bridge_node/set_parameters", bad).results[0]
            assert not r.successful and "mode must be one of" in r.reason
            assert t.call(Trigger, "/sim_bridge_node/next_episode", timeout_s=60).success
            wait_for(lambda: len(outcomes) >= 2, 60, "the realtime episode's outcome")
            out = outcomes[1]
            assert (out["episode"], out["steps"], out["init_state"], out["held_steps"]) == (1, 4, 4, 4)
            hold = np.array([0.0] * 6 + [-1.0])
            assert out["actions_sha256"] == hashlib.sha256(hold.tobytes() * 4).hexdigest()
        assert bridge.alive()
    assert launch.processes == []


@pytest.mark.parametrize("image_size", [0, 48])
def test_the_bridge_renders_at_the_checkpoint_s_image_size(image_size, tmp_path):
    """image_size 0 (the default): the size of the checkpoint it is told, else the project's default."""
    from robossm_ros.data.episode import IMAGE_SIZE
    from robossm_ros.models.checkpoint import save_policy
    from robossm_ros.models.icrt import _TINY_ENCODER, ICRTConfig, ICRTPolicy
    from robossm_ros.nodes.sim_bridge_params import image_size_for, parameters, validate_parameter

    ckpt = save_policy(ICRTPolicy(ICRTConfig.from_name("tiny", encoder={**_TINY_ENCODER, "image_size": 40})),
                       tmp_path / "ckpt40")
    assert {p.name: p.default for p in parameters()}["image_size"] == 0
    assert image_size_for(image_size, str(ckpt)) == (image_size or 40)
    assert image_size_for(image_size, "") == (image_size or IMAGE_SIZE)
    assert "image_size must be an int in [32, 1024]" in validate_parameter("image_size", 16)
