"""policy_node pointed at a real robot (this test plays it), over DDS on loopback: the lifecycle, cameras of
another size and encoding, and the robot's own joint names.

One node process (``autostart:=false``, lockstep, a 48 px checkpoint) serves the whole walk, its topics
remapped to the robot's: the agentview camera is a 1280x720 bgr8 sensor_msgs/Image, the wrist camera a
1280x720 JPEG sensor_msgs/CompressedImage, both made from the 48 px frames of a demo (upscaled 15x into
the centre, other content around it); joint_states carry Franka names, shuffled, with extra joints.

- configure with a mapping that lacks two joints: refused naming both, the node stays unconfigured;
  fixed while unconfigured, configure succeeds; inactive: observations get no action;
- activate: actions flow, equal to an in-process run of the same checkpoint and prompt on the 48 px
  frames (the agentview path exactly; the JPEG wrist camera within JPEG's tolerance, and exactly equal
  to the in-process run fed the same decoded frames);
- a joint_states message lacking a mapped joint is dropped, naming it;
- deactivate: no action message for 1 s of observations; activate again: the same observations get the
  same actions as after the first activation (the kept prompt state, not prefilled again);
- cleanup, then shutdown: the process exits with code 0.

Both ends use ``config/fastdds_large_frames.xml``, as the README tells a robot with raw frames above 512 KB
to: over Fast DDS's default transports a reliable stream of 2.76 MB frames sometimes stalls for good (this
walk then waited 15 s for an action: in 1 of 3 runs on a 2-core machine, and in CI). Fast DDS reads the
profile once per process, when its first participant starts, so the walk runs in a fresh interpreter.
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.ros.launcher import Launcher

pytestmark = pytest.mark.ros

S = 48  # 720 = 15 * 48: the 1280x720 frames hold the 48 px frames exactly
PANDA = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
REMAPS = {"camera/agentview/image_raw": "/robot/front/color/image_raw",
          "camera/wrist/image_raw/compressed": "/robot/hand/color/image_raw/compressed",
          "joint_states": "/robot/joint_states", "action": "/robot/policy/action"}
N_OBS = 6
REPO = Path(__file__).resolve().parents[2]
PROFILE = REPO / "config" / "fastdds_large_frames.xml"


def _assets(root):
    import torch

    from robossm_ros.data.bag_write import write_episode
    from robossm_ros.data.cli import synthetic_episode
    from robossm_ros.models.checkpoint import save_policy
    from robossm_ros.models.registry import build_policy
    from robossm_ros.models.icrt import _TINY_ENCODER
    from robossm_ros.models.robossm import RoboSSMConfig

    torch.manual_seed(0)
    cfg = RoboSSMConfig.from_name("tiny", encoder={**_TINY_ENCODER, "image_size": S})
    ckpt = save_policy(build_policy("robossm", cfg), root / "ckpt48")
    bags = [write_episode(root / f"demo_{i}", synthetic_episode(steps=10 + i, image_size=S, seed=10 + i))
            for i in range(2)]
    query = synthetic_episode(steps=N_OBS, image_size=S, seed=99)
    return ckpt, bags, query


def _robot_frame(small, seed):
    """``small`` upscaled 15x into the centre of a 1280x720 frame; around it a colour gradient (a real
    scene's size as a JPEG) that the node's centred crop must cut away."""
    rng = np.random.default_rng(seed)
    xx = np.linspace(0, 1, 1280)[None, :, None]
    yy = np.linspace(0, 1, 720)[:, None, None]
    big = (rng.uniform(0, 255, 3) * xx + rng.uniform(0, 255, 3) * (1 - yy)).clip(0, 255).astype(np.uint8)
    big = np.array(np.broadcast_to(big, (720, 1280, 3)))
    big[:, 280:1000] = np.repeat(np.repeat(small, 15, 0), 15, 1)
    return big


def _reference(ckpt, bags, frames):
    """Actions of the checkpoint in this process: prompt prefilled from ``bags``, then ``frames`` stepped."""
    import torch

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.data.policy_io import clip_action, policy_obs
    from robossm_ros.models.checkpoint import load_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the node (torch_threads 1)
    try:
        policy = load_policy(ckpt)
        state = policy.prefill([read_episode(b) for b in bags], gamma=1.0)
        out = []
        for agentview, wrist, jp, gr in frames:
            a, state = policy.step(policy_obs({"agentview": agentview, "wrist": wrist, "joint_pos": jp,
                                               "gripper": gr}), state)
            out.append(clip_action(np.asarray(a, np.float64).reshape(-1)))
        return np.array(out)
    finally:
        torch.set_num_threads(threads)


def test_lifecycle_any_camera_and_renamed_joints(ros_install, tmp_path):
    """The walk (:func:`walk`) in a fresh interpreter whose Fast DDS, and its node's, reads the profile."""
    env = {**os.environ, "FASTDDS_DEFAULT_PROFILES_FILE": str(PROFILE)}
    code = ("import sys, pathlib\n"
            "from tests.nodes.test_policy_node_robot import walk\n"
            "walk(pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]))\n")
    res = subprocess.run([sys.executable, "-c", code, str(ros_install), str(tmp_path)], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=600)
    print(res.stdout)
    rc = res.returncode
    assert rc == 0, f"the walk failed (exit {rc}):\n{res.stdout[-4000:]}\n{res.stderr[-8000:]}"


def walk(ros_install: Path, tmp_path: Path) -> None:
    """The whole walk of the module docstring; raises AssertionError at the first step that fails."""
    from PIL import Image as PILImage
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage, Image, JointState

    from robossm_ros.nodes import convert
    from robossm_ros.nodes.camera import CameraFit

    from .rosutil import TestNode, wait_for

    ckpt, bags, q = _assets(tmp_path)
    # the robot's messages for each query step, made from the 48 px frames
    robot = []
    fit = CameraFit((S, S))
    decoded_wrist = []
    for k in range(N_OBS):
        front = _robot_frame(q.agentview[k], seed=k)
        img = Image(height=720, width=1280, encoding="bgr8", step=1280 * 3,
                    data=np.ascontiguousarray(front[:, :, ::-1]).tobytes())
        buf = io.BytesIO()
        PILImage.fromarray(_robot_frame(q.wrist[k], seed=100 + k)).save(buf, "JPEG", quality=90)
        jpeg = CompressedImage(format="rgb8; jpeg compressed bgr8", data=buf.getvalue())
        decoded_wrist.append(fit.from_compressed(jpeg.data))
        vals = np.concatenate([q.joint_pos[k], q.gripper[k]])
        order = [3, 8, 1, 6, 0, 5, 7, 2, 4]
        joints = JointState(name=["torso_lift"] + [PANDA[i] for i in order] + ["head_pan"],
                            position=[0.25] + [float(vals[i]) for i in order] + [-1.0])
        robot.append((img, jpeg, joints))

    with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
        node = launch.start("policy_node", remaps=REMAPS, params={
            "checkpoint": str(ckpt), "prompt_bags": [str(b) for b in bags], "mode": "lockstep",
            "autostart": False, "wrist.transport": "compressed", "agentview.reliability": "reliable",
            "proprio_joint_names": PANDA[:7],
            "diagnostics_period_s": 0.25})
        with TestNode(launch.domain_id, "robot") as t:
            actions, diags = [], []
            t.node.create_subscription(JointState, REMAPS["action"], lambda m: actions.append(m), 100)
            t.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: diags.extend(
                {kv.key: kv.value for kv in st.values} | {"_message": st.message} for st in m.status), 10)
            reliable = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
            pubs = {"front": t.node.create_publisher(Image, REMAPS["camera/agentview/image_raw"], reliable),
                    "hand": t.node.create_publisher(CompressedImage, REMAPS["camera/wrist/image_raw/compressed"],
                                                    qos_profile_sensor_data),
                    "joints": t.node.create_publisher(JointState, REMAPS["joint_states"], qos_profile_sensor_data)}

            def lifecycle(transition: int, timeout_s=120.0) -> bool:
                req = ChangeState.Request(transition=Transition(id=transition))
                return t.call(ChangeState, "/policy_node/change_state", req, timeout_s=timeout_s).success

            def state() -> str:
                return t.call(GetState, "/policy_node/get_state", timeout_s=60).current_state.label

            def set_param(name, ptype, value):
                req = SetParameters.Request(parameters=[Parameter(name, ptype, value).to_parameter_msg()])
                return t.call(SetParameters, "/policy_node/set_parameters", req).results[0]

            def send(k, stamp):
                img, jpeg, joints = robot[k]
                for m in (img, jpeg, joints):
                    m.header.stamp = convert.ns_to_stamp(stamp)
                pubs["joints"].publish(joints)
                pubs["hand"].publish(jpeg)
                pubs["front"].publish(img)

            def stamps():
                return [convert.stamp_to_ns(a.header.stamp) for a in actions]

            def run_episode(base):
                """Send the N_OBS observations one at a time, each once answered (re-sent if a frame was
                lost: a re-send of the same stamp is answered once); return their actions."""
                out = []
                for k in range(N_OBS):
                    s = base + k * 50_000_000
                    for _ in range(10):
                        send(k, s)
                        if _answered(s):
                            break
                    got = [a for a in actions if convert.stamp_to_ns(a.header.stamp) == s]
                    assert got, f"no action for observation {k} (stamp {s}); log:\n{node.log_text()}"
                    out.append(np.asarray(got[0].position))
                return np.array(out)

            def _answered(s):
                try:
                    wait_for(lambda: s in stamps(), 1.5, f"an action for stamp {s}")
                    return True
                except AssertionError:
                    return False

            # ---------------------------------------------------------------- unconfigured
            assert state() == "unconfigured"
            assert not lifecycle(Transition.TRANSITION_CONFIGURE)  # two joints unmapped
            assert state() == "unconfigured"
            log = node.log_text()
            assert ("configure failed: proprio_joint_names: no robot joint given for the checkpoint's "
                    "['robot0_finger_joint1', 'robot0_finger_joint2']") in log, log
            assert "Traceback" not in log
            r = set_param("proprio_joint_names", Parameter.Type.STRING_ARRAY, PANDA)  # fixable while unconfigured
            assert r.successful, r.reason

            # ---------------------------------------------------------------- inactive
            assert lifecycle(Transition.TRANSITION_CONFIGURE)
            assert state() == "inactive"
            wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "the node's subscriptions")
            r = set_param("mode", Parameter.Type.STRING, "realtime")
            assert not r.successful and "mode is read-only (read by configure; policy_node is inactive" in r.reason
            for k in range(3):
                send(k, 500_000_000 + k)
                time.sleep(0.05)
            wait_for(lambda: diags and diags[-1].get("lifecycle_state") == "inactive", 10, "inactive diagnostics")
            time.sleep(0.3)
            assert actions == [], "an inactive node published an action"

            # ---------------------------------------------------------------- active
            assert lifecycle(Transition.TRANSITION_ACTIVATE)
            assert state() == "active"
            prefill_s = diags[-1]["prompt_prefill_s"]
            first = run_episode(1_000_000_000)
            agentview_raw = [(q.agentview[k], q.wrist[k], q.joint_pos[k], q.gripper[k]) for k in range(N_OBS)]
            same_pixels = [(q.agentview[k], decoded_wrist[k], q.joint_pos[k], q.gripper[k]) for k in range(N_OBS)]
            ref_exact = _reference(ckpt, bags, same_pixels)
            ref_raw = _reference(ckpt, bags, agentview_raw)
            # the 1280x720 bgr8 camera is exactly the 48 px frames; the JPEG one is the frames the helper decodes
            np.testing.assert_allclose(first, ref_exact, atol=1e-6)
            # ... and within JPEG's tolerance of the raw 48 px frames it was made from: the JPEG moves the
            # actions far less than showing the wrist camera another scene (its negative) does
            other = [(q.agentview[k], 255 - q.wrist[k], q.joint_pos[k], q.gripper[k])
                     for k in range(N_OBS)]
            jpeg_err = float(np.abs(first - ref_raw).max())
            scene_change = float(np.abs(_reference(ckpt, bags, other) - ref_raw).max())
            print(f"JPEG wrist camera: max |action - raw-frame action| = {jpeg_err:.2e}; another wrist "
                  f"scene moves it by {scene_change:.2e}")
            assert jpeg_err < 0.05 and jpeg_err < 0.1 * scene_change, (jpeg_err, scene_change)
            wait_for(lambda: float(diags[-1].get("agentview_convert_ms_p50", "nan")) > 0, 5, "conversion times")
            d = diags[-1]
            print(f"node conversion p50: agentview (1280x720 bgr8) {d['agentview_convert_ms_p50']} ms, "
                  f"wrist (1280x720 JPEG) {d['wrist_convert_ms_p50']} ms")

            # a joint_states message lacking a mapped joint: dropped, the joint named
            bad = JointState(name=[n for n in PANDA if n != "panda_joint3"], position=[0.0] * 8)
            pubs["joints"].publish(bad)
            wait_for(lambda: int(diags[-1].get("dropped_joint_states", 0)) >= 1, 10, "a dropped joint_states")
            assert "field 'name' lacks ['panda_joint3']" in node.log_text()

            # ---------------------------------------------------------------- deactivate: silence
            assert lifecycle(Transition.TRANSITION_DEACTIVATE)
            n = len(actions)
            t_end = time.monotonic() + 1.0
            k = 0
            while time.monotonic() < t_end:
                send(k % N_OBS, 2_000_000_000 + k * 50_000_000)
                k += 1
                time.sleep(0.05)
            time.sleep(0.3)
            assert len(actions) == n, f"{len(actions) - n} actions while inactive"
            assert state() == "inactive"

            # ---------------------------------------------------------------- activate again: same actions
            assert lifecycle(Transition.TRANSITION_ACTIVATE)
            again = run_episode(3_000_000_000)
            np.testing.assert_allclose(again, first, atol=1e-9)
            wait_for(lambda: diags[-1].get("lifecycle_state") == "active", 5, "active diagnostics")
            assert diags[-1]["prompt_prefill_s"] == prefill_s  # the kept prompt state: no prefill again
            assert node.log_text().count("prompt: 2 demos") == 1

            # ---------------------------------------------------------------- cleanup, shutdown
            assert lifecycle(Transition.TRANSITION_DEACTIVATE)
            assert lifecycle(Transition.TRANSITION_CLEANUP)
            assert state() == "unconfigured"
            assert "model, prompt and topics freed" in node.log_text()
            assert lifecycle(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            node.proc.wait(20)
        assert node.proc.returncode == 0, node.log_text()
        assert "finalized (from unconfigured): exiting" in node.log_text()
