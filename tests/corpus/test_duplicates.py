"""The adversarial corpus, duplicated names (issue 33): one rule, every reader.

A sensor_msgs/JointState naming a joint twice with different positions was read two ways: the bag reader took
the first copy (``bags inspect --check`` OK, ``eval --offline`` and prompts accepted the bag), the live
policy_node the last (its action was the one for the second value). Now both refuse it, by the one rule of
:func:`robossm_ros.data.contract.duplicate_names_problem`: a bag with one line naming the bag, topic, message
(step) and joint; the node drops the message with one warning naming the topic and the joint, keeps its
Longhorn state and answers the next valid observation. The same for the action's names, an object_poses
TFMessage naming an object twice (``robossm train``), two cameras remapped onto one topic and joint_states
remapped onto the action topic (configure refuses: the node would read the other camera's frames, or its own
actions). A prompt that lists one bag twice keeps both (the documented choice: a bag listed twice counts twice).
"""
from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.data import bag_write
from robossm_ros.data.bag_format import typestore
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.contract import OBJECT_POSES_TYPE, TopicMap, load_contract
from robossm_ros.data.episode import EpisodeInfo
from robossm_ros.ros.launcher import Launcher

from tests.data.bag_helpers import demo_streams, make_msg, write_raw_bag
from tests.nodes.test_policy_node_robot import _reference

from .conftest import record
from .test_bad_inputs import SIZE, expect_clear_error, run_cli, tree_digest

TASKS = ["pick_up_the_tomato_sauce_and_place_it_in_the_basket", "pick_up_the_cream_cheese_and_place_it_in_the_basket"]
JOINT = load_contract().joint_names[1]  # robot0_joint2


def _twice(streams: dict, role: str, step: int, name: str, value: float) -> None:
    """Message ``step`` of ``role`` names ``name`` once more, at the end, with another ``value``."""
    topic = TopicMap().resolve(role)
    ns, m = streams[topic][1][step]
    streams[topic][1][step] = (ns, make_msg("js", ns, names=list(m.name) + [name],
                                            values=list(m.position) + [value]))


def _dup_bag(path: Path, seed: int, role: str = "joint_states", name: str = JOINT, task: str = TASKS[0],
             poses: bool = False) -> Path:
    """A demo bag (demo_info: exact pairing) whose step 2 names ``name`` twice on ``role`` (or, ``poses``,
    whose object_poses message 2 names an object twice)."""
    ep = synthetic_episode(steps=6, image_size=SIZE, seed=seed)
    streams = demo_streams(ep, with_info=True)
    info_topic = TopicMap().resolve("demo_info")
    streams[info_topic][1][0][1].task = task
    if poses:
        rng = np.random.default_rng(seed)
        xyz = rng.normal(size=(len(ep), 2, 3))
        msgs = []
        for k, ns in enumerate(ep.stamps_ns.tolist()):
            names = ("plate_1", "plate_1") if k == 2 else ("bowl_1", "plate_1")
            p = np.concatenate([xyz[k], np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))], -1)
            msgs.append((ns, bag_write._object_poses_msg(typestore(), ns, "world", names, p)))
        streams[TopicMap().resolve("object_poses")] = (OBJECT_POSES_TYPE, msgs)
    else:
        _twice(streams, role, 2, name, 0.75)
    return write_raw_bag(path, streams)


@pytest.fixture(scope="module")
def dup_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("dup_bags")
    return {"joint": _dup_bag(root / "joint_twice", 1),
            "action": _dup_bag(root / "action_twice", 2, role="action", name="gripper"),
            "poses": _dup_bag(root / "object_twice", 3, poses=True)}


@pytest.mark.parametrize("name, says", [("joint", [f"'{JOINT}' twice", "'/joint_states'", "step 2"]),
                                        ("action", ["'gripper' twice", "'/action'", "step 2"]),
                                        ("poses", ["'plate_1' twice", "'/object_poses'", "message 2"])])
def test_bags_inspect_check_refuses_a_name_listed_twice(dup_bags, name, says):
    bag = dup_bags[name]
    before = tree_digest(bag)
    expect_clear_error(f"bags inspect --check: {name} listed twice", ["bags", "inspect", "--check", str(bag)],
                       str(bag), *says)
    assert tree_digest(bag) == before


def test_eval_offline_refuses_a_bag_naming_a_joint_twice(tmp_path):
    from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, save_policy

    """Three bags a task, a prompt of two and one query: every bag of the first task, the bad one included, is
    read (before the rule the sweep ran to the end on the first copy)."""
    root = tmp_path / "bags"
    for t, task in enumerate(TASKS):
        for i in range(3 - (t == 0)):
            ep = synthetic_episode(steps=6, image_size=SIZE, seed=10 * t + i)
            ep.info = EpisodeInfo(suite="libero_object", task=task, init_state_index=100 + i)
            bag_write.write_episode(root / task / f"demo_{i:03d}", ep)
    bad = _dup_bag(root / TASKS[0] / "demo_002", 7)
    ckpt = save_policy(RoboSSMPolicy(RoboSSMConfig.from_name("tiny")), tmp_path / "ck")
    expect_clear_error("eval --offline: a bag naming a joint twice",
                       ["eval", "--offline", "--checkpoint", f"m={ckpt}", "--bags", str(root), "--tasks", *TASKS,
                        "--prompt-demos", "2", "--queries", "1", "--out", str(tmp_path / "out")],
                       str(bad), f"'{JOINT}' twice")


def test_train_refuses_object_poses_naming_an_object_twice(dup_bags, tmp_path):
    d = tmp_path / "bags" / TASKS[0]
    shutil.copytree(dup_bags["poses"], d / "demo_000")
    expect_clear_error("train: object_poses naming an object twice",
                       ["train", "--bags", str(tmp_path / "bags"), "--out", str(tmp_path / "run"), "--model",
                        "robossm", "--image-size", str(SIZE)],
                       str(d / "demo_000"), "'plate_1' twice")


def test_a_prompt_refuses_the_bag_and_keeps_a_bag_listed_twice_twice(dup_bags, tiny_checkpoint, tmp_path):
    """policy_node's prompt (at start-up and at run time: the same code): the bag naming a joint twice is
    refused naming it, the prompt as it was; one good bag listed twice is two demonstrations (documented)."""
    from robossm_ros.models.checkpoint import load_policy
    from robossm_ros.nodes.prompt import PromptManager

    good = bag_write.write_episode(tmp_path / "good", synthetic_episode(steps=6, image_size=SIZE, seed=5))
    pm = PromptManager(load_policy(tiny_checkpoint), image_size=(SIZE, SIZE))
    pm.set_sources([str(good)])
    with pytest.raises(ValueError) as exc:
        pm.set_sources([str(good), str(dup_bags["joint"])])
    msg = str(exc.value)
    clear = str(dup_bags["joint"]) in msg and f"'{JOINT}' twice" in msg and "\n" not in msg
    record("prompt: a bag naming a joint twice", "clear_error" if clear else "unclear", msg)
    assert clear and pm.n_demos == 1, msg
    pm.set_sources([str(good), str(good)])
    record("prompt: one bag listed twice", "handled" if pm.n_demos == 2 else "unclear", pm.describe())
    assert pm.n_demos == 2 and pm.n_steps == 12


# --------------------------------------------------------------------------------------------- live

@pytest.mark.ros
def test_policy_node_drops_a_joint_named_twice_and_answers_the_next(ros_install, tiny_checkpoint, prompt_bags,
                                                                     tmp_path):
    from sensor_msgs.msg import Image, JointState
    from std_srvs.srv import Trigger

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.nodes import convert

    from ..nodes.rosutil import TestNode, wait_for

    q = read_episode(prompt_bags[0])
    c = convert.wire_contract()
    with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
        node = launch.start("policy_node", params={
            "checkpoint": str(tiny_checkpoint), "prompt_bags": [str(p) for p in prompt_bags], "mode": "lockstep",
            "diagnostics_period_s": 0.2})
        failing = {  # configure refuses, the process exits with code 2 and one line
            "two cameras remapped onto one topic": (
                launch.start("policy_node", params={"checkpoint": str(tiny_checkpoint)},
                             remaps={"__ns": "/e1", "camera/wrist/image_raw": "camera/agentview/image_raw"}),
                ["agentview and wrist are both '/e1/camera/agentview/image_raw'"]),
            "joint_states remapped onto the action topic": (
                launch.start("policy_node", params={"checkpoint": str(tiny_checkpoint)},
                             remaps={"__ns": "/e2", "joint_states": "action"}),
                ["joint_states and action are both '/e2/action'"]),
        }
        with TestNode(launch.domain_id, "corpus_duplicates") as t:
            actions = []
            t.node.create_subscription(JointState, c.action_topic, lambda m: actions.append(m), 100)
            pubs = {"agentview": t.node.create_publisher(Image, c.agentview_topic, 10),
                    "wrist": t.node.create_publisher(Image, c.wrist_topic, 10),
                    "joint_states": t.node.create_publisher(JointState, c.joint_states_topic, 10)}
            assert t.call(Trigger, "/policy_node/reset", timeout_s=180).success
            wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 20, "subscriptions")

            def send(k, stamp, twice=None):
                js = convert.arrays_to_joint_state(q.joint_pos[k], q.gripper[k], stamp)
                if twice is not None:  # the first copy holds the true value, the second another one
                    js.name = list(js.name) + [JOINT]
                    js.position = list(js.position) + [twice]
                pubs["joint_states"].publish(js)
                pubs["agentview"].publish(convert.array_to_image(q.agentview[k], stamp))
                pubs["wrist"].publish(convert.array_to_image(q.wrist[k], stamp))

            def action_for(stamp):
                got = [a for a in actions if convert.stamp_to_ns(a.header.stamp) == stamp]
                return np.asarray(got[0].position) if got else None

            def answer(k, stamp):
                for _ in range(10):  # a frame lost in transit: re-sent (lockstep answers a stamp once)
                    send(k, stamp)
                    try:
                        wait_for(lambda: action_for(stamp) is not None, 1.5, f"an action for stamp {stamp}")
                    except AssertionError:
                        continue
                    return action_for(stamp)
                raise AssertionError(f"no action for stamp {stamp}; log:\n{node.log_text()}")

            first = answer(0, 1000)
            for _ in range(3):
                send(1, 2000, twice=0.75)
                time.sleep(0.3)
            line = f"dropping malformed message: joint_states: field 'name' lists '{JOINT}' twice (entries 1 and 9)"
            wait_for(lambda: line in node.log_text(), 10, "the warning naming the topic and the joint")
            then = answer(2, 3000)
            assert action_for(2000) is None, "the observation naming a joint twice was answered"
            assert node.alive()
            frames = [(q.agentview[k], q.wrist[k], q.joint_pos[k], q.gripper[k]) for k in (0, 2)]
            ref = _reference(tiny_checkpoint, prompt_bags, frames)  # the dropped observation never stepped
            np.testing.assert_allclose(np.stack([first, then]), ref, atol=1e-6)
            ok = node.alive() and node.log_text().count(line) == 1  # throttled: three drops, one line
            record("live: joint_states naming a joint twice (then a valid observation)", "handled" if ok else "unclear",
                   line)
            assert ok, node.log_text()
            for case, (proc, names) in failing.items():
                try:
                    proc.proc.wait(60)
                except subprocess.TimeoutExpired:
                    record(f"start-up: {case}", "unclear", "configured: still running after 60 s")
                    pytest.fail(f"{case}: configured, still running after 60 s:\n{proc.log_text()}")
                log = proc.log_text()
                lines = [ln for ln in log.splitlines() if ln.startswith("policy_node: ")]
                clear = (proc.proc.returncode == 2 and "Traceback" not in log and bool(lines)
                         and all(n in lines[-1] for n in names))
                record(f"start-up: {case}", "clear_error" if clear else "unclear", lines[-1] if lines else log[-500:])
                assert clear, log
