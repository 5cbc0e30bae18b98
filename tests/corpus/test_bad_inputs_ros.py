"""The adversarial corpus over ROS: bad parameters, messages and files against running nodes (issue 12).

Few processes, many cases: one realtime policy_node (a language checkpoint with real-looking
normalisation statistics, so 1e38 overflows float32 as it does in the shipped checkpoint), one lockstep
node started with ``prompt_bags:=[]``, one with no prompt_bags at all, and the start-up failures (each
exits at once), all started together in their own namespaces on one leased domain. The evaluation
over ROS (simulator included) is killed three ways in ``test_eval_over_ros_killed``.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from robossm_ros.ros.launcher import Launcher

from .conftest import CASES, TALLY, record

pytestmark = pytest.mark.ros

STATS = {"proprio": {"mean": [0.0] * 9, "std": [0.2] * 7 + [0.01, 0.01]},
         "actions": {"mean": [0.0] * 7, "std": [0.5] * 7}}
SIZE = 32


def _checkpoint(path: Path, variant: str = "icil") -> Path:
    import torch

    from robossm_ros.models.checkpoint import save_policy
    from robossm_ros.models.registry import build_policy
    from robossm_ros.models.robossm import RoboSSMConfig

    torch.manual_seed(0)
    policy = build_policy("robossm", RoboSSMConfig.from_name("tiny", variant=variant))
    policy.set_normalization(STATS)
    return save_policy(policy, path)


def _alive_pids(pids) -> list[int]:
    out = []
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] != "Z":
                    out.append(pid)
        except (FileNotFoundError, ProcessLookupError):
            pass
    return out


class Robot:
    """This test's publishers and subscribers for one namespaced policy_node."""

    def __init__(self, t, ns: str, ep):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import Image, JointState

        from robossm_ros.nodes import convert

        self.t, self.ns, self.ep, self.convert = t, ns, ep, convert
        c = convert.wire_contract()
        self.actions: list = []
        self.diags: list[dict] = []
        self.diag_times: list[float] = []
        self.pubs = {"agentview": t.node.create_publisher(Image, f"{ns}/{c.agentview_topic}", 50),
                     "wrist": t.node.create_publisher(Image, f"{ns}/{c.wrist_topic}", 50),
                     "joint_states": t.node.create_publisher(JointState, f"{ns}/{c.joint_states_topic}", 50)}
        self.action_pub = t.node.create_publisher(JointState, f"{ns}/{c.action_topic}", 50)
        t.node.create_subscription(JointState, f"{ns}/{c.action_topic}", self._on_action, 200)
        t.node.create_subscription(DiagnosticArray, f"{ns}/diagnostics", self._on_diag, 20)
        self._own_actions = set()

    def _on_action(self, m):
        stamp = self.convert.stamp_to_ns(m.header.stamp)
        if stamp not in self._own_actions:
            self.actions.append(stamp)

    def _on_diag(self, m):
        for st in m.status:
            if st.name.startswith("policy_node"):
                self.diags.append({kv.key: kv.value for kv in st.values} | {"_message": st.message,
                                                                             "_level": int.from_bytes(st.level, "little")
                                                                             if isinstance(st.level, bytes) else int(st.level)})
                self.diag_times.append(time.monotonic())

    def diag(self) -> dict:
        return self.diags[-1] if self.diags else {}

    def send(self, k: int, stamp: int, joints=None, **image_fields):
        ep, cv = self.ep, self.convert
        img = cv.array_to_image(ep.agentview[k % len(ep)], stamp)
        for key, v in image_fields.items():
            setattr(img, key, v)
        jp, gr = ep.joint_pos[k % len(ep)].copy(), ep.gripper[k % len(ep)].copy()
        if joints is not None:
            idx, value = joints
            (jp if idx < 7 else gr)[idx if idx < 7 else idx - 7] = value
        msg = cv.arrays_to_joint_state(np.zeros(7), np.zeros(2), stamp)
        msg.position = [float(v) for v in np.concatenate([jp, gr])]  # unchecked: NaN / 1e300 go out as is
        self.pubs["joint_states"].publish(msg)
        self.pubs["agentview"].publish(img)
        self.pubs["wrist"].publish(cv.array_to_image(ep.wrist[k % len(ep)], stamp))

    def stream(self, n: int, rate_hz: float = 20.0, **kw) -> list[int]:
        stamps = []
        for k in range(n):
            stamps.append(time.time_ns())
            self.send(k, stamps[-1], **kw)
            time.sleep(1.0 / rate_hz)
        return stamps

    def answered(self, stamps) -> int:
        return len(set(self.actions) & set(stamps))

    def set_params(self, params: dict, atomic: bool = False):
        from rcl_interfaces.srv import SetParameters, SetParametersAtomically
        from rclpy.parameter import Parameter

        msgs = []
        for name, value in params.items():
            if isinstance(value, tuple):  # (type, value): send exactly this type
                msgs.append(Parameter(name, value[0], value[1]).to_parameter_msg())
            else:
                msgs.append(Parameter(name, value=value).to_parameter_msg())
        if atomic:
            req = SetParametersAtomically.Request(parameters=msgs)
            return self.t.call(SetParametersAtomically, f"{self.ns}/policy_node/set_parameters_atomically", req,
                               timeout_s=90).result
        req = SetParameters.Request(parameters=msgs)
        return self.t.call(SetParameters, f"{self.ns}/policy_node/set_parameters", req, timeout_s=90).results[0]


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


def test_bad_inputs_to_running_policy_nodes(ros_install, prompt_bags, tmp_path):
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from robossm_ros.data import bag_read, bag_write
    from robossm_ros.data.contract import TopicMap

    from ..nodes.rosutil import TestNode
    from .test_bad_inputs import tree_digest

    good = prompt_bags[0]
    ep = bag_read.read_episode(good)
    lang_ckpt = _checkpoint(tmp_path / "lang", "icil-lang")
    ckpt = _checkpoint(tmp_path / "plain")
    nan_ckpt = Path(shutil.copytree(ckpt, tmp_path / "nan_ckpt"))
    from safetensors.torch import load_file, save_file

    w = {k: v.clone() for k, v in load_file(str(nan_ckpt / "model.safetensors")).items()}
    w["head.0.weight"][1, 2] = float("nan")
    save_file(w, str(nan_ckpt / "model.safetensors"), metadata={"format": "pt"})
    huge = bag_read.read_episode(good)
    huge.gripper[3, 1] = 1e38
    huge_bag = tmp_path / "huge_bag"
    bag_write._write_bag(huge_bag, huge, TopicMap())
    nan = bag_read.read_episode(good)
    nan.joint_pos[2, 4] = float("nan")
    nan_bag = tmp_path / "nan_bag"
    bag_write._write_bag(nan_bag, nan, TopicMap())
    loop = tmp_path / "loop_dir"
    shutil.copytree(good, loop / "t" / "demo_000")
    (loop / "t" / "up").symlink_to(loop)
    loop_only = tmp_path / "loop_only"
    loop_only.mkdir()
    (loop_only / "l").symlink_to(loop_only)
    files_before = {p: tree_digest(p) for p in (lang_ckpt, ckpt, nan_ckpt, huge_bag, nan_bag, Path(good))}

    log_dir = tmp_path / "logs"
    with Launcher(install=ros_install, log_dir=log_dir) as launch:
        def start(ns, params, extra=None):
            return launch.start("policy_node", params=params, remaps={"__ns": f"/{ns}"}, extra_args=extra)

        lang = start("lang", {"checkpoint": str(lang_ckpt), "prompt_bags": [str(good)], "mode": "realtime",
                              "diagnostics_period_s": 0.25, "instruction": "pick up the butter"})
        lock = start("lock", {"checkpoint": str(ckpt), "mode": "lockstep", "diagnostics_period_s": 0.25},
                     ["--ros-args", "-p", "prompt_bags:=[]"])
        unset = start("unset", {"checkpoint": str(ckpt), "mode": "lockstep"})  # no prompt_bags at all
        failing = {  # start-up errors: (process, what the one line must name)
            "NaN weight": (start("e1", {"checkpoint": str(nan_ckpt), "prompt_bags": [str(good)]}),
                           [str(nan_ckpt / "model.safetensors"), "'head.0.weight'", "non-finite"]),
            "1e38 joint in a prompt bag": (start("e2", {"checkpoint": str(ckpt), "prompt_bags": [str(huge_bag)]}),
                                           [str(huge_bag), "field 'gripper' must be at most 1e+06"]),
            "symlink loop as prompt": (start("e3", {"checkpoint": str(ckpt), "prompt_bags": [str(loop_only)]}),
                                       [str(loop_only), "no rosbag2 bags found"]),
            "gamma:=1 (an integer)": (start("e4", {"checkpoint": str(ckpt)}, ["--ros-args", "-p", "gamma:=1"]),
                                      ["gamma", "INTEGER", "DOUBLE"]),
            "control_rate_hz 0.001": (start("e5", {"checkpoint": str(ckpt), "control_rate_hz": 0.001}),
                                      ["control_rate_hz must be in [1, 1000] Hz"]),
            "prompt_bags:=[a,1] (a list rcl does not parse)": (  # issue 20: an RCLError traceback
                start("e6", {"checkpoint": str(ckpt)}, ["--ros-args", "-p", "prompt_bags:=[a,1]"]),
                ["prompt_bags:=[a,1]", "prompt_bags must be a list of strings"]),
        }
        procs = [lang, lock, unset] + [p for p, _ in failing.values()]
        with TestNode(launch.domain_id, "corpus_robot") as t:
            # --------------------------------------------------------------- start-up
            n_before = len(CASES)
            for case, (proc, names) in failing.items():
                try:
                    proc.proc.wait(120)
                except subprocess.TimeoutExpired:
                    record(f"start-up: {case}", "hang", "still running after 120 s")
                    continue
                log = proc.log_text()
                lines = [ln for ln in log.splitlines() if ln.startswith("policy_node: ")]
                if "Traceback" in log:
                    record(f"start-up: {case}", "crash", log[-1500:])
                elif proc.proc.returncode == 2 and lines and all(n in lines[-1] for n in names):
                    record(f"start-up: {case}", "clear_error", lines[-1])
                else:
                    record(f"start-up: {case}", "unclear", f"rc={proc.proc.returncode} {log[-800:]}")
            bad = [c for c in CASES[n_before:] if c[1] != "clear_error"]
            assert not bad, bad
            for ns, proc, case in (("lang", lang, "language checkpoint"), ("lock", lock, "prompt_bags:=[]"),
                                   ("unset", unset, "no prompt_bags parameter")):
                try:
                    ok = t.call(Trigger, f"/{ns}/policy_node/reset", timeout_s=180).success
                except TimeoutError as exc:
                    ok = False
                    record(f"start-up: {case}", "hang" if proc.alive() else "crash", str(exc) + proc.log_text()[-800:])
                else:
                    record(f"start-up: {case}", "handled" if ok else "crash", proc.log_text()[-300:])
                assert ok, proc.log_text()
            # the warm-up ran before "ready"
            log = lang.log_text()
            assert "warmed up in" in log and log.index("warmed up in") < log.index("]: ready ("), log[-2000:]

            L = Robot(t, "/lang", ep)
            K = Robot(t, "/lock", ep)
            assert _wait(lambda: all(p.get_subscription_count() for r in (L, K) for p in r.pubs.values()), 30)
            assert _wait(lambda: L.diag().get("prompt_demos") == "1" and K.diag().get("prompt_demos") == "0", 30)

            def keeps_answering(case, n=20, need=4):
                stamps = L.stream(n)
                _wait(lambda: L.answered(stamps) >= need, 3)
                got = L.answered(stamps)
                if not lang.alive():
                    record(case, "crash", lang.log_text()[-1000:])
                elif got >= need:
                    record(case, "handled", f"{got}/{n} valid observations answered after it")
                else:
                    record(case, "unclear", f"only {got}/{n} valid observations answered after it")
                return got

            assert keeps_answering("baseline: valid observations", need=4) >= 4

            # ------------------------------------------------------------- live bad messages
            c = L.convert.wire_contract()
            from sensor_msgs.msg import JointState

            for case, send in [
                ("mono16 image (an encoding the node does not decode)", lambda s: L.send(0, s, encoding="mono16")),
                ("image data too short", lambda s: L.send(0, s, data=b"\x00" * 7)),
                ("16x16 image with a step shorter than a row",
                 lambda s: L.send(0, s, height=16, width=16, step=40, data=b"\x00" * 640)),
                ("5 of 9 joints", lambda s: L.pubs["joint_states"].publish(
                    JointState(name=list(c.joint_names)[:5], position=[0.0] * 5))),
                ("NaN joint", lambda s: L.send(0, s, joints=(3, float("nan")))),
            ]:
                before = sum(int(L.diag().get(f"dropped_{n}", 0)) for n in ("agentview", "joint_states"))
                send(time.time_ns())
                dropped = _wait(lambda: sum(int(L.diag().get(f"dropped_{n}", 0))
                                            for n in ("agentview", "joint_states")) > before, 5)
                got = keeps_answering(f"live: {case}", n=10, need=2)
                assert dropped and got >= 2, (case, L.diag())

            # ------------------------------------------------------------- huge values, live
            # over MAX_ABS_VALUE (1e6), the bound a bag's values have: dropped at conversion (issue 20: 1e7
            # and 1e30 were answered)
            for value in (1e7, 1e30, 1e38, 1e300):
                dropped = int(L.diag().get("dropped_joint_states", 0))
                huge = L.stream(3, joints=(8, value))
                _wait(lambda: int(L.diag().get("dropped_joint_states", 0)) > dropped, 5)
                assert int(L.diag().get("dropped_joint_states", 0)) > dropped and not L.answered(huge), L.diag()
                got = keeps_answering(f"live: a {value:g} gripper value (then 20 valid)", n=20, need=5)
                assert got >= 5
            assert "field 'position' must be at most 1e+06 in magnitude" in lang.log_text()

            # ------------------------------------------------------------- a stamp 0.45 s ahead, a burst
            L.send(0, time.time_ns() + 450_000_000)
            stamps = L.stream(8)
            _wait(lambda: L.answered(stamps) >= 3, 2)
            got = L.answered(stamps)
            record("live: one observation stamped 0.45 s ahead (then 8 valid)",
                   "handled" if got >= 3 else "unclear", f"{got}/8 answered")
            assert got >= 3
            burst = L.stream(300, rate_hz=200.0)  # 10x the camera rate for 1.5 s
            assert lang.alive()
            got_burst = L.answered(burst)
            got = keeps_answering(f"live: a 10x burst (answered {got_burst}/300 during it), then 20 valid", n=20)
            assert got >= 4

            # ------------------------------------------------------------- parameters
            def refused(case, res, *names):
                ok = not res.successful and all(n in res.reason for n in names) and "\n" not in res.reason
                record(f"param: {case}", "clear_error" if ok else "unclear", res.reason)
                assert ok, res.reason

            r = L.set_params({"instruction": "pick up the ketchup and place it in the basket"})
            record("param: instruction set at run time (language checkpoint)",
                   "handled" if r.successful else "crash", r.reason)
            assert r.successful, r.reason
            assert _wait(lambda: "instruction 'pick up the ketchup" in lang.log_text(), 10)
            r = L.set_params({"gamma": 0.5, "prompt_bags": [str(good), str(tmp_path / "missing_bag")]}, atomic=True)
            refused("gamma=0.5 with a missing prompt bag (atomic)", r, "prompt_bags", "missing_bag")
            time.sleep(0.6)
            assert L.diag().get("gamma") == "1" and L.diag().get("prompt_demos") == "1", L.diag()
            refused("control_rate_hz 0.001", L.set_params({"control_rate_hz": 0.001}), "control_rate_hz", "[1, 1000]")
            refused("gamma as a string", L.set_params({"gamma": (Parameter.Type.STRING, "half")}),
                    "gamma must be a double", "'half'")
            refused("an undeclared parameter", L.set_params({"gama": 0.5}), "no parameter(s) ['gama']")
            refused("a read-only parameter", L.set_params({"mode": "lockstep"}), "mode is read-only")
            refused("prompt_bags of integers", L.set_params({"prompt_bags": (Parameter.Type.INTEGER_ARRAY, [1, 2])}),
                    "prompt_bags must be a list of strings")
            refused("a prompt bag with a 1e38 joint", L.set_params({"prompt_bags": [str(huge_bag)]}),
                    str(huge_bag), "at most 1e+06")
            refused("a prompt bag with a NaN joint", L.set_params({"prompt_bags": [str(nan_bag)]}),
                    str(nan_bag), "must be finite")
            refused("one prompt bag listed 2000 times", L.set_params({"prompt_bags": [str(good)] * 2000}),
                    "prompt_bags: 1999 demonstrations besides the 1", "at most 64")  # issue 20: 24 GB
            t0 = time.monotonic()
            refused("a symlink loop as prompt_bags", L.set_params({"prompt_bags": [str(loop_only)]}),
                    "no rosbag2 bags found")
            r = L.set_params({"prompt_bags": [str(loop)]})  # a loop around one good bag: read once
            record("param: prompt_bags with a symlink loop around a bag", "handled" if r.successful else "unclear",
                   r.reason)
            assert r.successful and time.monotonic() - t0 < 60, r.reason
            assert t.call(Trigger, "/lang/policy_node/reset", timeout_s=30).success  # still answers
            # diagnostics_period_s takes effect
            assert L.set_params({"diagnostics_period_s": 1.0}).successful
            time.sleep(1.5)
            n0 = len(L.diag_times)
            time.sleep(3.2)
            gaps = np.diff(L.diag_times[n0 - 1:])
            ok = len(gaps) >= 2 and float(np.median(gaps)) > 0.7
            record("param: diagnostics_period_s 0.25 -> 1.0 takes effect", "handled" if ok else "unclear",
                   f"gaps {gaps.round(2).tolist()}")
            assert ok, gaps
            assert L.set_params({"diagnostics_period_s": 0.25}).successful
            # record_max_steps reaches the recorder
            assert L.set_params({"record_max_steps": 3}).successful
            assert t.call(Trigger, "/lang/policy_node/start_recording").success
            # the node reads the action topic only while recording: its subscription joins this test's own
            assert _wait(lambda: L.action_pub.get_subscription_count() >= 2, 10)
            base = time.time_ns()
            for k in range(6):
                s = base + k * 50_000_000
                L.send(k, s)
                L._own_actions.add(s)
                L.action_pub.publish(L.convert.action_to_msg(np.clip(ep.actions[k], -1, 1), s))
                time.sleep(0.03)
            time.sleep(0.3)
            r = t.call(Trigger, "/lang/policy_node/stop_recording", timeout_s=60)
            ok = r.success and "live demo of 3 steps" in r.message
            record("param: record_max_steps=3 caps a recording", "handled" if ok else "unclear", r.message)
            assert ok, r.message
            assert keeps_answering("after every parameter case", n=20) >= 4

            # ------------------------------------------------------------- lockstep node
            def lock_triple(stamp, joints=None):
                K.send(1, stamp, joints=joints)

            lock_triple(5_000_000_000)
            assert _wait(lambda: 5_000_000_000 in K.actions, 10), K.diag()
            lock_triple(4_000_000_000)  # older than the last answered one
            ok = _wait(lambda: "older than the last answered" in K.diag().get("_message", "")
                       and int(K.diag().get("dropped_old", 0)) >= 3, 5)
            warn = K.diag().get("_level") == 1
            ok = ok and warn and "older than the last answered" in lock.log_text()
            record("lockstep: an observation older than the last answered", "handled" if ok else "unclear",
                   str(K.diag()))
            assert ok, K.diag()
            lock_triple(6_000_000_000, joints=(2, 1e300))
            lock_triple(7_000_000_000)
            ok = _wait(lambda: 7_000_000_000 in K.actions, 10) and 6_000_000_000 not in K.actions
            record("lockstep: a 1e300 joint, then a valid observation", "handled" if ok else "unclear",
                   str(K.diag()))
            assert ok
            for i in range(100):  # a burst of 100 observations as fast as they go
                lock_triple(8_000_000_000 + i * 1000)
            lock_triple(9_000_000_000)
            ok = _wait(lambda: 9_000_000_000 in K.actions, 15) and lock.alive()
            n_burst = sum(8_000_000_000 <= s < 9_000_000_000 for s in K.actions)
            record(f"lockstep: a burst of 100 (answered {n_burst}), then one more", "handled" if ok else "unclear",
                   str(K.diag()))
            assert ok
        pids = [p.pid for p in procs]
        codes = launch.stop_all()
    for name in ("policy_node",):
        assert name in codes
    left = _alive_pids(pids)
    TALLY["orphans"] += len(left)
    assert not left
    assert {p: tree_digest(p) for p in files_before} == files_before  # nothing was modified


# ------------------------------------------------------------------------------------------ eval over ROS

def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().split(")")[-1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.sim
def test_eval_over_ros_killed(ros_install, prompt_bags, tmp_path):
    """The evaluator SIGKILLed and SIGTERMed, and the bridge killed, each in episode 2 of 3: no process is
    left running and episode 1's record is kept. The checkpoint takes 32 px images and no --image-size
    is given: the size comes from the checkpoint (it used to default to 64: every frame dropped)."""
    from robossm_ros.jsonl import read_jsonl
    from robossm_ros.ros.launcher import resolve_executable, ros_environment

    ckpt = _checkpoint(tmp_path / "ck")
    env = ros_environment(0, ros_install)
    env.pop("ROS_DOMAIN_ID")
    exe = str(resolve_executable("robossm", env))
    runs = {}
    for how in ("SIGKILL evaluator", "SIGTERM evaluator", "kill the bridge"):
        d = tmp_path / how.replace(" ", "_")
        d.mkdir()
        cmd = [exe, "eval", "--over-ros", "--checkpoint", str(ckpt), "--prompt-bags", *map(str, prompt_bags),
               "--episodes", "3", "--max-steps", "40", "--init-state", "0", "--install", str(ros_install),
               "--log-dir", str(d / "logs"), "--out", str(d / "result.json")]
        err = open(d / "stderr.txt", "w")
        runs[how] = (subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err, cwd=tmp_path), d, err)
    deadline = time.monotonic() + 420
    pending = dict(runs)
    children: dict[str, list[int]] = {}
    while pending and time.monotonic() < deadline:
        for how, (proc, d, _) in list(pending.items()):
            kids = _children(proc.pid)
            if kids:
                children[how] = sorted(set(children.get(how, [])) | set(kids))
            # in episode 2 now: the record of episode 1 is written, then its progress line printed
            if (len(read_jsonl(d / "result.episodes.jsonl", quiet=True)) >= 1
                    and "episode 1/" in (d / "stderr.txt").read_text()):
                if how == "kill the bridge":
                    bridge = [k for k in children[how] if "sim_bridge_node" in _cmdline(k)]
                    os.kill(bridge[0], signal.SIGKILL)
                else:
                    proc.send_signal(signal.SIGKILL if how.startswith("SIGKILL") else signal.SIGTERM)
                del pending[how]
            elif proc.poll() is not None:
                del pending[how]
        time.sleep(0.2)
    for how, (proc, d, err) in runs.items():
        try:
            rc = proc.wait(120)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = None
        err.close()
        text = (d / "stderr.txt").read_text()
        finished = sum(ln.startswith("episode ") and " success=" in ln for ln in text.splitlines())  # progress
        records = read_jsonl(d / "result.episodes.jsonl", quiet=True)
        lost = max(0, finished - len(records))
        TALLY["records_lost"] += lost
        left = []
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:
            left = _alive_pids(children.get(how, []))
            if not left:
                break
            time.sleep(0.2)
        TALLY["orphans"] += len(left)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        errors = [ln for ln in text.splitlines() if ln.startswith("error:")]
        if how == "kill the bridge":
            clear = rc == 1 and errors and "sim_bridge_node exited with code -9" in errors[0]
        elif how.startswith("SIGTERM"):
            clear = rc == 130 and errors and "interrupted" in errors[0]
        else:
            clear = rc == -signal.SIGKILL
        ok = bool(clear) and not left and lost == 0 and finished >= 1 and "Traceback" not in text
        record(f"eval --over-ros: {how} in episode 2", "handled" if ok else ("crash" if "Traceback" in text
                                                                            else "unclear"),
               f"rc={rc} finished={finished} records={len(records)} left={left} errors={errors[:1]}")
        assert ok, (how, rc, finished, len(records), left, text[-2000:])
        assert records[0]["episode"] == 0 and records[0]["steps"] == 40
