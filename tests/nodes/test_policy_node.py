"""policy_node as the installed executable against a fake robot (this test's publishers) and a bag.

One node process serves the whole scenario (start-up costs a few seconds): autostart reaches active;
actions stamped with the observation they answer; malformed messages dropped without killing the node;
no action from stale input; deactivate silences a realtime node and activate resumes it; live recording
of a played bag into the prompt; prompt changes by parameter and service.
"""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from robossm_ros.ros.launcher import Launcher, resolve_executable

pytestmark = pytest.mark.ros


def test_the_node_takes_the_checkpoint_s_image_size_without_a_parameter(tmp_path):
    """A 40 px checkpoint and no parameter naming a size: configure fits every camera to 40x40."""
    import rclpy
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from robossm_ros.models.checkpoint import save_policy
    from robossm_ros.models.icrt import _TINY_ENCODER, ICRTConfig, ICRTPolicy
    from robossm_ros.nodes.discovery import default_local_discovery
    from robossm_ros.nodes.params import parameters
    from robossm_ros.nodes.policy_node import PolicyNode
    from robossm_ros.ros.launcher import DomainLease

    ckpt = save_policy(ICRTPolicy(ICRTConfig.from_name("tiny", encoder={**_TINY_ENCODER, "image_size": 40})),
                       tmp_path / "ckpt40")
    assert not [p.name for p in parameters() if "size" in p.name]
    ctx = rclpy.Context()
    default_local_discovery()
    with DomainLease() as lease:
        rclpy.init(context=ctx, domain_id=lease.domain_id)
        try:
            node = PolicyNode(context=ctx, parameter_overrides=[Parameter("checkpoint", value=str(ckpt)),
                                                                Parameter("autostart", value=False)])
            try:
                assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.configure_error
                assert node.inputs.image_hw == (40, 40)
                assert {fit.out_hw for fit in node.inputs.fits.values()} == {(40, 40)}
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)


def test_a_crop_box_larger_than_the_frames_is_named_in_the_diagnostics(tiny_checkpoint):
    """A crop_box larger than the camera frames drops every frame: the diagnostics say that the frames are
    dropped and why, not "no message yet" (issue 20; in process: no topic traffic)."""
    import rclpy
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from robossm_ros.nodes import convert
    from robossm_ros.nodes.discovery import default_local_discovery
    from robossm_ros.nodes.policy_node import PolicyNode
    from robossm_ros.ros.launcher import DomainLease

    ctx = rclpy.Context()
    default_local_discovery()
    with DomainLease() as lease:
        rclpy.init(context=ctx, domain_id=lease.domain_id)
        try:
            node = PolicyNode(context=ctx, parameter_overrides=[
                Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("autostart", value=False),
                Parameter("agentview.crop_box", value=[0, 0, 640, 480])])
            try:
                assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.configure_error
                assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
                frame = np.zeros((32, 32, 3), np.uint8)
                for k in range(3):
                    stamp = time.time_ns()
                    node.inputs.on_image("agentview", convert.array_to_image(frame, stamp))
                    node.inputs.on_image("wrist", convert.array_to_image(frame, stamp))
                    node.inputs.on_joints(convert.arrays_to_joint_state(np.zeros(7), np.zeros(2), stamp))
                node.control.tick()
                published = []
                node._pub_diag.publish = published.append
                node._publish_diagnostics()
                status = published[0].status[0]
                assert status.level == status.WARN, status
                assert status.message == ("every agentview message dropped (3 since its last valid one): "
                                          "camera/agentview/image_raw: crop_box [0, 0, 640, 480] (x, y, width, "
                                          "height) does not fit in a 32x32 (WxH) frame"), status.message
            finally:
                node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)


def _diag(store):
    return store[-1] if store else {}


def test_policy_node_end_to_end(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image, JointState
    from std_srvs.srv import Trigger

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.data.contract import load_contract
    from robossm_ros.nodes import convert

    from .rosutil import TestNode, wait_for

    bag_a, bag_b = prompt_bags
    ep = read_episode(bag_a)
    c = convert.wire_contract()
    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        node = launch.start("policy_node", params={
            "checkpoint": str(tiny_checkpoint), "prompt_bags": [str(bag_a)], "mode": "realtime",
            "max_obs_age_s": 0.5, "diagnostics_period_s": 0.25})
        with TestNode(launch.domain_id) as t:
            actions, diags = [], []
            t.node.create_subscription(JointState, "action", lambda m: actions.append(m), 100)

            def on_diag(m):
                for st in m.status:
                    if st.name.startswith("policy_node"):
                        diags.append({kv.key: kv.value for kv in st.values} | {"_message": st.message})
            t.node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
            pubs = {"agentview": t.node.create_publisher(Image, c.agentview_topic, 10),
                    "wrist": t.node.create_publisher(Image, c.wrist_topic, 10),
                    "joint_states": t.node.create_publisher(JointState, c.joint_states_topic, 10)}
            t.call(Trigger, "/policy_node/reset", timeout_s=120)  # up = loaded and prefilled
            wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "subscriptions")
            wait_for(lambda: _diag(diags).get("prompt_demos") == "1", 10, "diagnostics with prompt_demos 1")
            assert _diag(diags)["prompt_steps"] == str(len(ep))

            def send(k, stamp, **bad):
                img = convert.array_to_image(ep.agentview[k], stamp)
                for key, v in bad.items():
                    setattr(img, key, v)
                pubs["agentview"].publish(img)
                pubs["wrist"].publish(convert.array_to_image(ep.wrist[k], stamp))
                pubs["joint_states"].publish(convert.arrays_to_joint_state(ep.joint_pos[k], ep.gripper[k], stamp))

            def answered(stamps):
                return {convert.stamp_to_ns(a.header.stamp) for a in actions} & set(stamps)

            # fresh observations -> actions stamped with them
            sent = []
            for k in range(10):
                sent.append(time.time_ns())
                send(k, sent[-1])
                time.sleep(0.05)
            wait_for(lambda: len(answered(sent)) >= 3, 10, "actions answering fresh observations")
            a = actions[-1]
            assert list(a.name) == list(load_contract().action_names)
            vals = np.asarray(a.position)
            assert vals.shape == (7,) and np.all(np.isfinite(vals)) and np.all(np.abs(vals) <= 1)
            assert len(answered(sent)) == len({convert.stamp_to_ns(x.header.stamp) for x in actions})

            # malformed messages: dropped, the node keeps serving
            names = list(c.joint_names)
            pubs["joint_states"].publish(JointState(name=names[:5], position=[0.0] * 5))
            send(0, time.time_ns(), encoding="mono16")  # an encoding the node does not decode
            send(0, time.time_ns(), data=b"\x00" * 7)
            wait_for(lambda: int(_diag(diags).get("dropped_agentview", 0)) >= 2
                     and int(_diag(diags).get("dropped_joint_states", 0)) >= 1, 10, "dropped counts")
            assert node.alive()
            fresh = [time.time_ns()]
            send(1, fresh[0])
            wait_for(lambda: answered(fresh), 5, "an action after malformed messages")

            # stale input: no action, a warning naming the stale inputs
            n_before = len(actions)
            stale = [time.time_ns() - 5 * 10**9 + i for i in range(5)]
            for i, s in enumerate(stale):
                send(i, s)
                time.sleep(0.05)
            wait_for(lambda: "old" in _diag(diags).get("_message", ""), 5, "a stale warning in diagnostics")
            time.sleep(0.3)
            assert not answered(stale) and len(actions) == n_before
            assert int(_diag(diags)["stale_ticks"]) > 0
            assert "no action: agentview is 5.0" in node.log_text()
            assert "cannot use this camera: camera/agentview/image_raw: encoding 'mono16' is not supported" \
                in node.log_text()

            # lifecycle (autostart made it active): deactivate -> silence at once, activate -> actions again
            from lifecycle_msgs.msg import Transition
            from lifecycle_msgs.srv import ChangeState, GetState

            def lifecycle(tid):
                return t.call(ChangeState, "/policy_node/change_state",
                              ChangeState.Request(transition=Transition(id=tid)), timeout_s=60).success
            assert t.call(GetState, "/policy_node/get_state").current_state.label == "active"
            assert lifecycle(Transition.TRANSITION_DEACTIVATE)
            n_before = len(actions)
            quiet = []
            for k in range(20):  # 1 s of fresh observations at 20 Hz
                quiet.append(time.time_ns())
                send(k % 5, quiet[-1])
                time.sleep(0.05)
            time.sleep(0.2)
            assert len(actions) == n_before and not answered(quiet)
            assert lifecycle(Transition.TRANSITION_ACTIVATE)
            fresh = []
            for k in range(10):
                fresh.append(time.time_ns())
                send(k, fresh[-1])
                time.sleep(0.05)
            wait_for(lambda: len(answered(fresh)) >= 3, 10, "actions after activating again")

            # live recording: a demo bag played onto the topics becomes a prompt demo; the node reads the
            # action topic only meanwhile (otherwise its own actions would come back to it every step)
            def reads_actions():
                return any(i.node_name == "policy_node" for i in t.node.get_subscriptions_info_by_topic(
                    f"/{c.action_topic}"))

            assert not reads_actions()
            assert t.call(Trigger, "/policy_node/start_recording").success
            wait_for(reads_actions, 10, "the node's action subscription while recording")
            # --start-delay: the player waits for a subscriber on each topic, and this test node's own action
            # subscription satisfies that on the action topic before the policy node's new one is matched
            # (seen on 2026-12-24 under load: the first 3 actions lost, a 9-step demo of 12)
            res = subprocess.run([str(resolve_executable("robossm", launch.env)), "bags", "play", str(bag_b),
                                  "--wait-timeout", "30", "--start-delay", "1.0"], env=launch.env,
                                 capture_output=True, text=True, timeout=120)
            assert res.returncode == 0, res.stderr
            time.sleep(0.3)
            r = t.call(Trigger, "/policy_node/stop_recording", timeout_s=60)
            n_b = len(read_episode(bag_b))
            assert r.success and f"live demo of {n_b} steps" in r.message, r.message
            wait_for(lambda: not reads_actions(), 10, "no action subscription after the recording")
            wait_for(lambda: _diag(diags).get("prompt_demos") == "2", 10, "prompt_demos 2")
            assert _diag(diags)["prompt_steps"] == str(len(ep) + n_b)

            # prompt by parameter: extend with a bag, reject a bad path, clear
            def set_bags(paths):
                req = SetParameters.Request(parameters=[
                    Parameter("prompt_bags", Parameter.Type.STRING_ARRAY, paths).to_parameter_msg()])
                return t.call(SetParameters, "/policy_node/set_parameters", req, timeout_s=60).results[0]
            assert set_bags([str(bag_a), str(bag_b)]).successful
            wait_for(lambda: _diag(diags).get("prompt_demos") == "3", 10, "prompt_demos 3")
            r = set_bags([str(tmp_path / "missing_bag")])
            assert not r.successful and "missing_bag" in r.reason
            assert t.call(Trigger, "/policy_node/clear_prompt").success
            wait_for(lambda: _diag(diags).get("prompt_demos") == "0", 10, "prompt_demos 0")
            fresh = [time.time_ns()]
            send(2, fresh[0])
            wait_for(lambda: answered(fresh), 5, "an action with an empty prompt")
        assert node.alive()
        codes = launch.stop_all()
    assert codes["policy_node"] == 0, node.log_text()


def test_policy_node_lockstep_with_icrt(ros_install, prompt_bags, tmp_path):
    """The same node serves an ICRT checkpoint; lockstep answers each observation exactly once."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image, JointState
    from std_srvs.srv import Trigger

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.nodes import convert

    from .conftest import make_tiny_checkpoint
    from .rosutil import TestNode, wait_for

    ckpt = make_tiny_checkpoint(tmp_path / "icrt", "icrt")
    ep = read_episode(prompt_bags[0])
    c = convert.wire_contract()
    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        node = launch.start("policy_node", params={
            "checkpoint": str(ckpt), "prompt_bags": [str(p) for p in prompt_bags], "mode": "lockstep",
            "diagnostics_period_s": 0.2})
        with TestNode(launch.domain_id) as t:
            actions, diags = [], []
            t.node.create_subscription(JointState, "action", lambda m: actions.append(m), 100)
            t.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: diags.append(
                {kv.key: kv.value for st in m.status for kv in st.values}), 10)
            pubs = {"agentview": t.node.create_publisher(Image, c.agentview_topic, 10),
                    "wrist": t.node.create_publisher(Image, c.wrist_topic, 10),
                    "joint_states": t.node.create_publisher(JointState, c.joint_states_topic, 10)}
            t.call(Trigger, "/policy_node/reset", timeout_s=120)
            wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "subscriptions")
            wait_for(lambda: diags and diags[-1].get("model") == "icrt", 10, "diagnostics naming the icrt model")
            assert diags[-1]["prompt_demos"] == "2"

            def send(k, stamps):
                s_a, s_w, s_j = stamps
                pubs["joint_states"].publish(convert.arrays_to_joint_state(ep.joint_pos[k], ep.gripper[k], s_j))
                pubs["agentview"].publish(convert.array_to_image(ep.agentview[k], s_a))
                pubs["wrist"].publish(convert.array_to_image(ep.wrist[k], s_w))

            def stamps_of():
                return [convert.stamp_to_ns(a.header.stamp) for a in actions]

            send(0, (1000, 1000, 1000))  # lockstep ignores age: old stamps are fine
            wait_for(lambda: stamps_of() == [1000], 10, "one action for stamp 1000")
            send(0, (1000, 1000, 1000))  # the bridge re-sent it: the cached action again, no new step
            wait_for(lambda: len(actions) >= 2, 10, "the re-sent action")
            time.sleep(0.2)
            assert stamps_of() == [1000, 1000] and list(actions[1].position) == list(actions[0].position)
            send(1, (2000, 2000, 1999))  # stamps disagree: not one observation
            send(2, (3000, 3000, 3000))
            wait_for(lambda: 3000 in stamps_of(), 10, "an action for stamp 3000")
            assert 2000 not in stamps_of() and 1999 not in stamps_of()
            wait_for(lambda: diags[-1].get("episode_steps") == "2", 5, "episode_steps 2 (two policy steps)")
            assert t.call(Trigger, "/policy_node/reset").success
            wait_for(lambda: diags[-1].get("episode_steps") == "0", 5, "episode_steps 0 after reset")
        assert node.alive()


def test_policy_node_bad_checkpoint_exits_with_clear_error(ros_install, prompt_bags, tmp_path):
    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        node = launch.start("policy_node", params={"checkpoint": str(tmp_path / "nope"),
                                                   "prompt_bags": [str(prompt_bags[0])]})
        node.proc.wait(60)
        assert node.proc.returncode == 2
        assert f"{tmp_path / 'nope'}: not a checkpoint directory" in node.log_text()
        bad = launch.start("policy_node", params={"checkpoint": str(tmp_path / "nope"), "gamma": 1.5})
        bad.proc.wait(60)
        assert bad.proc.returncode == 2 and "gamma (beta-scaling) must be in (0, 1], got 1.5" in bad.log_text()


def test_start_up_parameter_typos_and_unparsable_overrides_are_named(ros_install, tmp_path):
    """Each node warns about `-p gama:=0.5`, naming every override it does not have, and refuses
    `-p prompt_bags:=[a,1]` (a list rcl does not parse) in one line naming the parameter, not an RCLError
    traceback (issue 20)."""
    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        typo = launch.start("policy_node", params={"checkpoint": str(tmp_path / "nope")},
                            extra_args=["--ros-args", "-p", "gama:=0.5", "-p", "wrist.crop:=[1,2]"])
        mixed = launch.start("policy_node", params={"checkpoint": str(tmp_path / "nope")},
                             extra_args=["--ros-args", "-p", "prompt_bags:=[a,1]"])
        bridge = launch.start("sim_bridge_node", params={"mode": "bogus"},  # refused before any simulator
                              extra_args=["--ros-args", "-p", "render_detial:=fast"])
        for proc in (typo, mixed, bridge):
            proc.proc.wait(120)
            assert proc.proc.returncode == 2 and "Traceback" not in proc.log_text(), proc.log_text()
        assert ("policy_node has no parameter(s) 'gama' (did you mean 'gamma'?), 'wrist.crop' (did you mean "
                "'wrist.crop_box'?): ignored" in typo.log_text()), typo.log_text()
        lines = [ln for ln in mixed.log_text().splitlines() if ln.startswith("policy_node: ")]
        assert lines == ["policy_node: cannot parse the parameter override 'prompt_bags:=[a,1]' (Sequence should be "
                         "of same type. Value type 'integer' do not belong): prompt_bags must be a list of strings, "
                         "e.g. -p \"prompt_bags:=['first', 'second']\" (quote an item that reads as a number or "
                         "bool)"], mixed.log_text()
        assert "sim_bridge_node has no parameter(s) 'render_detial' (did you mean 'render_detail'?)" in bridge.log_text()


def test_policy_node_serves_an_mtl_language_checkpoint(ros_install, prompt_bags, tmp_path):
    """An MTL (language-only) checkpoint: the instruction parameter conditions it, prompt bags are
    not prefilled, and it answers observations like any other."""
    from sensor_msgs.msg import Image, JointState
    from std_srvs.srv import Trigger

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.nodes import convert

    from .conftest import make_tiny_checkpoint
    from .rosutil import TestNode, wait_for

    ckpt = make_tiny_checkpoint(tmp_path / "mtl", "robossm", variant="mtl")
    ep = read_episode(prompt_bags[0])
    c = convert.wire_contract()
    with Launcher(install=ros_install, log_dir=tmp_path) as launch:
        node = launch.start("policy_node", params={
            "checkpoint": str(ckpt), "prompt_bags": [str(prompt_bags[0])], "mode": "lockstep",
            "instruction": "pick up the ketchup and place it in the basket"})
        with TestNode(launch.domain_id) as t:
            actions = []
            t.node.create_subscription(JointState, "action", lambda m: actions.append(m), 100)
            pubs = {"agentview": t.node.create_publisher(Image, c.agentview_topic, 10),
                    "wrist": t.node.create_publisher(Image, c.wrist_topic, 10),
                    "joint_states": t.node.create_publisher(JointState, c.joint_states_topic, 10)}
            t.call(Trigger, "/policy_node/reset", timeout_s=120)
            wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "subscriptions")
            pubs["joint_states"].publish(convert.arrays_to_joint_state(ep.joint_pos[0], ep.gripper[0], 1000))
            pubs["agentview"].publish(convert.array_to_image(ep.agentview[0], 1000))
            pubs["wrist"].publish(convert.array_to_image(ep.wrist[0], 1000))
            wait_for(lambda: actions, 20, "an action from the MTL policy")
            assert len(actions[0].position) == 7
        assert node.alive()
    log = "\n".join(p.read_text(errors="replace") for p in tmp_path.glob("*.log"))
    assert "pick up the ketchup" in log and "MTL checkpoint takes no demonstrations" in log
