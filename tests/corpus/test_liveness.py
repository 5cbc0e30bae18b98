"""The adversarial corpus: liveness, shared resources and the shutdown bound (issue 33).

- a node SIGSTOPped in episode 2 of ``robossm eval --over-ros`` (policy_node; the bridge): reported within
  10 s naming it, the episode recorded as stalled after episode 1's record, no process left running;
- an episode that makes no progress while both nodes are heard (policy_node recording a demonstration);
- two evaluations on one ROS_DOMAIN_ID (different TMPDIR: their lock files never meet): the second refuses
  in one line naming the domain and the first's nodes, starts nothing, and the first finishes untouched;
- a lease on a domain another process uses without one (what ``robossm bench ros`` and the tests take);
- the latency probe of ``robossm bench ros`` against a SIGSTOPped policy_node;
- ``robossm bags play`` to a subscriber stopped mid-play;
- the shutdown bound: policy_node told to shut down while active, a stopped node stopped by the launcher,
  a node whose clean-up hangs.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from robossm_ros.jsonl import read_jsonl
from robossm_ros.nodes.spin import EXIT_BOUND_S, FLUSH_S
from robossm_ros.ros import launcher
from robossm_ros.ros.launcher import DomainLease, Launcher, resolve_executable, ros_environment

from .conftest import TALLY, record
from .test_bad_inputs_ros import _alive_pids, _checkpoint, _children, _cmdline

pytestmark = pytest.mark.ros

REPORT_S = 10.0  # a stalled node is reported within this (issue 33's target)
BAG = Path(__file__).resolve().parents[2] / "bags" / "libero_object" / \
    "pick_up_the_cream_cheese_and_place_it_in_the_basket" / "demo_000"


def _env(ros_install, tmpdir: Path | None = None) -> dict:
    env = ros_environment(0, ros_install)
    env.pop("ROS_DOMAIN_ID")
    if tmpdir is not None:  # another TMPDIR: another lock directory for domain leases
        tmpdir.mkdir(parents=True, exist_ok=True)
        env["TMPDIR"] = str(tmpdir)
    return env


class Eval:
    """One ``robossm eval --over-ros`` process with its stderr, records and children."""

    def __init__(self, ros_install, ckpt, bags, d: Path, *args: str, env=None):
        d.mkdir(parents=True, exist_ok=True)
        self.d, self.err_path = d, d / "stderr.txt"
        cmd = [str(resolve_executable("robossm", _env(ros_install))), "eval", "--over-ros", "--checkpoint", str(ckpt),
               "--prompt-bags", *map(str, bags), "--init-state", "0", "--install", str(ros_install),
               "--log-dir", str(d / "logs"), "--out", str(d / "result.json"), *args]
        self._err = open(self.err_path, "w")
        self.proc = subprocess.Popen(cmd, env=env or _env(ros_install), stdout=subprocess.DEVNULL, stderr=self._err,
                                     cwd=d)
        self.kids: set[int] = set()
        self.ended_at: float | None = None
        threading.Thread(target=self._watch, daemon=True).start()

    def _watch(self) -> None:
        self.proc.wait()
        self.ended_at = time.monotonic()

    def poll_children(self) -> None:
        self.kids |= set(_children(self.proc.pid))

    def child(self, name: str) -> int:
        """The pid of its node process running executable ``name``."""
        self.poll_children()
        return next(k for k in sorted(self.kids) if f"/lib/robossm_ros/{name} " in _cmdline(k))

    def stderr(self) -> str:
        return self.err_path.read_text()

    def log(self, name: str) -> str:
        logs = sorted((self.d / "logs").glob(f"{name}_*.log"))
        return logs[0].read_text(errors="replace") if logs else ""

    def records(self) -> list[dict]:
        return read_jsonl(self.d / "result.episodes.jsonl", quiet=True)

    def wait(self, timeout_s: float) -> int | None:
        deadline = time.monotonic() + timeout_s
        while self.proc.poll() is None and time.monotonic() < deadline:
            self.poll_children()
            time.sleep(0.1)
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
            rc = None
        else:
            rc = self.proc.returncode
        self._err.close()
        return rc

    def orphans(self, wait_s: float = 30.0) -> list[int]:
        """Its node processes still running ``wait_s`` after it ended (counted, then killed)."""
        deadline = time.monotonic() + wait_s
        left = _alive_pids(self.kids)
        while left and time.monotonic() < deadline:
            time.sleep(0.2)
            left = _alive_pids(self.kids)
        TALLY["orphans"] += len(left)
        for pid in left:
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGKILL)
        return left


def _until(pred, timeout_s: float, every=None) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if every is not None:
            every()
        if pred():
            return True
        time.sleep(0.1)
    return bool(pred())


def _errors(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error:")]


# ------------------------------------------------------------------------------------------ stalled nodes
@pytest.mark.sim
def test_eval_over_ros_with_a_node_stopped(ros_install, prompt_bags, tmp_path):
    """policy_node (the finding) and, in a second evaluation beside it, the bridge SIGSTOPped mid-way through
    episode 2 of 2: the run ends within 10 s with one line naming the node, episode 1's record is kept and
    episode 2 is recorded as stalled, and neither node is left running (the stopped one included)."""
    ckpt = _checkpoint(tmp_path / "ck")
    runs = {name: Eval(ros_install, ckpt, prompt_bags, tmp_path / f"stop_{name[:6]}", "--episodes", "2",
                       "--max-steps", "80") for name in ("policy_node", "sim_bridge_node")}
    stopped_at: dict[str, float] = {}
    deadline = time.monotonic() + 420
    while len(stopped_at) < len(runs) and time.monotonic() < deadline:
        for name, ev in runs.items():
            ev.poll_children()
            if name not in stopped_at and ev.proc.poll() is None and "started episode 1:" in ev.log("sim_bridge_node"):
                time.sleep(0.3)  # a few steps into episode 2
                os.kill(ev.child(name), signal.SIGSTOP)
                stopped_at[name] = time.monotonic()
            elif ev.proc.poll() is not None and name not in stopped_at:
                stopped_at[name] = float("nan")  # ended before: reported below
        time.sleep(0.1)
    for name, ev in runs.items():
        rc = ev.wait(120)
        took = (ev.ended_at or time.monotonic()) - stopped_at.get(name, float("nan"))
        text = ev.stderr()
        recs = ev.records()
        left = ev.orphans()
        errors = _errors(text)
        finished = sum(ln.startswith("episode ") and " success=" in ln for ln in text.splitlines())
        lost = max(0, finished - sum(r.get("reason") != "stalled" for r in recs))
        TALLY["records_lost"] += lost
        ok = (rc == 1 and len(errors) == 1 and f"{name} stalled" in errors[0] and "episode 2/2" in errors[0]
              and "stopped" in errors[0] and took <= REPORT_S and not left and lost == 0 and len(recs) == 2
              and recs[0]["reason"] == "max_steps" and recs[0]["steps"] == 80
              and recs[1]["reason"] == "stalled" and recs[1]["stalled_node"] == name and recs[1]["episode"] == 1
              and "Traceback" not in text)
        record(f"eval --over-ros: {name} SIGSTOPped in episode 2", "handled" if ok else
               ("hang" if rc is None or took > REPORT_S else "unclear"),
               f"rc={rc} reported after {took:.1f} s, records {[r.get('reason') for r in recs]}, left={left}, "
               f"errors={errors}")
        assert ok, (name, rc, took, recs, left, text[-3000:])


@pytest.mark.sim
def test_eval_over_ros_without_progress(ros_install, prompt_bags, tmp_path):
    """Both nodes heard, but no step taken: policy_node asked to record a demonstration mid-episode pauses
    its control, so the bridge's lockstep episode waits for an action that never comes. Reported after
    3 x --stall-timeout-s, naming the bridge's step and what the policy reports, not after the 5-minute
    episode limit."""
    from std_srvs.srv import Trigger

    from ..nodes.rosutil import TestNode

    ckpt = _checkpoint(tmp_path / "ck")
    ev = Eval(ros_install, ckpt, prompt_bags, tmp_path / "run", "--episodes", "1", "--max-steps", "300",
              "--stall-timeout-s", "3")
    assert _until(lambda: "started episode 0:" in ev.log("sim_bridge_node") or ev.proc.poll() is not None, 300,
                  ev.poll_children), ev.stderr()[-2000:]
    head = next(ln for ln in ev.stderr().splitlines() if ln.startswith("domain "))
    domain, ns = int(head.split()[1].rstrip(",")), head.split()[3].rstrip(",")
    with TestNode(domain, "corpus_operator") as t:
        res = t.call(Trigger, f"{ns}/policy_node/start_recording", timeout_s=30)
    t0 = time.monotonic()
    rc = ev.wait(120)
    took = time.monotonic() - t0
    text, recs, left = ev.stderr(), ev.records(), ev.orphans()
    errors = _errors(text)
    ok = (res.success and rc == 1 and len(errors) == 1 and "sim_bridge_node stalled" in errors[0]
          and "stayed at step" in errors[0] and "recording a demonstration" in errors[0] and took < 3 * 3 + REPORT_S
          and len(recs) == 1 and recs[0]["reason"] == "stalled" and recs[0]["stall"] == "no progress" and not left)
    record("eval --over-ros: no step while both nodes are heard (policy_node recording)",
           "handled" if ok else ("hang" if rc is None else "unclear"), f"rc={rc} after {took:.1f} s: {errors}")
    assert ok, (rc, took, recs, left, text[-3000:])


_SILENT_RESET = """
import os, signal, rclpy
from std_srvs.srv import Trigger
rclpy.init()
n = rclpy.create_node("policy_node")
def reset(req, res):
    os.kill(os.getpid(), signal.SIGSTOP)  # found, asked, and never answers (stopped mid-call)
    return res
n.create_service(Trigger, "~/reset", reset)
print("up", flush=True)
rclpy.spin(n)
"""


@pytest.mark.sim
def test_bridge_waiting_for_a_stopped_policy_reset(ros_install, tmp_path):
    """The bridge calls the policy's ~/reset before an episode's first observation and waited for the answer
    without a bound: a policy stopped after its service was found kept the episode from ever starting, with
    nothing in the log. Now policy_reset_timeout_s bounds the answer too: one error line, and the episode
    starts without it."""
    from std_srvs.srv import Trigger

    from ..nodes.rosutil import TestNode

    with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
        env = {**launch.env}
        policy = subprocess.Popen([sys.executable, "-c", _SILENT_RESET], env=env, stdout=subprocess.PIPE, text=True)
        try:
            assert policy.stdout.readline().strip() == "up"
            bridge = launch.start("sim_bridge_node", params={
                "image_size": 32, "autostart": False, "max_steps": 5, "policy_reset_service": "/policy_node/reset",
                "policy_reset_timeout_s": 2.0})
            with TestNode(launch.domain_id) as t:
                assert t.call(Trigger, "/sim_bridge_node/reset", timeout_s=240).success
                t0 = time.monotonic()
                started = _until(lambda: "started episode 0" in bridge.log_text(), 15)
                took = time.monotonic() - t0
        finally:
            os.kill(policy.pid, signal.SIGCONT)
            policy.kill()
            policy.wait()
        log = bridge.log_text()
    ok = started and "policy reset service '/policy_node/reset' did not answer within 2.0 s" in log and took < 10
    record("sim_bridge_node: the policy's ~/reset found, then never answering", "handled" if ok else "hang",
           f"episode started {took:.1f} s after the reset (timeout 2 s)" if started else log[-500:])
    assert ok, log[-2000:]


# ------------------------------------------------------------------------------------------ shared domains
@pytest.mark.sim
def test_two_evaluations_on_one_domain(ros_install, prompt_bags, tmp_path):
    """The finding: two evaluations on one ROS_DOMAIN_ID, each with its own TMPDIR, drove each other's
    policy_node ("No transition matching 1 found for current state inactive"). Now the second refuses before
    starting anything, in one line naming the domain, the first's processes and nodes, and how to pick
    another; the first finishes as if alone."""
    ckpt = _checkpoint(tmp_path / "ck")
    with DomainLease() as lease:  # held here: no other run of this machine takes the id meanwhile
        d = lease.domain_id
        first = Eval(ros_install, ckpt, prompt_bags, tmp_path / "first", "--episodes", "2", "--max-steps", "30",
                     "--domain-id", str(d), env=_env(ros_install, tmp_path / "tmp_first"))
        assert _until(lambda: "nodes ready" in first.stderr() or first.proc.poll() is not None, 300,
                      first.poll_children), first.stderr()[-2000:]
        t0 = time.monotonic()
        second = Eval(ros_install, ckpt, prompt_bags, tmp_path / "second", "--episodes", "2", "--max-steps", "30",
                      "--domain-id", str(d), env=_env(ros_install, tmp_path / "tmp_second"))
        rc2 = second.wait(120)
        took = time.monotonic() - t0
        rc1 = first.wait(300)
    text2 = second.stderr()
    errors = _errors(text2)
    started = [k for k in second.kids if "/lib/robossm_ros/policy_node " in _cmdline(k)
               or "/lib/robossm_ros/sim_bridge_node " in _cmdline(k)]
    ok_second = (rc2 == 1 and len(errors) == 1 and f"ROS_DOMAIN_ID {d} is already in use" in errors[0]
                 and "policy_node" in errors[0] and "sim_bridge_node" in errors[0] and "--domain-id" in errors[0]
                 and not list((tmp_path / "second" / "logs").glob("*.log")) and not started and took < 30)
    recs, left = first.records(), first.orphans() + second.orphans()
    ok_first = rc1 == 0 and [r["reason"] for r in recs] == ["max_steps", "max_steps"] and not left
    record("eval --over-ros: a second evaluation on the first's ROS_DOMAIN_ID (another TMPDIR)",
           "clear_error" if ok_second and ok_first else "unclear",
           f"second rc={rc2} after {took:.1f} s: {errors}; first rc={rc1}, records {len(recs)}")
    assert ok_second, (rc2, took, text2[-2000:])
    assert ok_first, (rc1, recs, first.stderr()[-2000:])


def test_a_lease_skips_a_domain_in_use(ros_install, tmp_path, monkeypatch):
    """``robossm bench ros`` and the tests lease a random free id: one whose lock file is free but which a
    process outside the leases uses (another TMPDIR, a robot's own nodes) is skipped, and asked for by id it
    is refused naming the node."""
    code = ("import rclpy; rclpy.init(); n = rclpy.create_node('someone_elses_node'); print('up', flush=True); "
            "rclpy.spin(n)")
    with DomainLease() as a, DomainLease() as b:
        busy, free = a.domain_id, b.domain_id
        env = {**_env(ros_install), "ROS_DOMAIN_ID": str(busy)}
        occupant = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        try:
            assert occupant.stdout.readline().strip() == "up"
            monkeypatch.setattr(launcher, "_LOCK_DIR", tmp_path / "locks")
            monkeypatch.setattr(launcher, "DOMAIN_IDS", [busy, free])
            got = []
            for _ in range(4):
                with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
                    got.append(launch.domain_id)
            with pytest.raises(RuntimeError) as err:
                Launcher(install=ros_install, log_dir=tmp_path / "logs", domain_id=busy)
        finally:
            occupant.kill()
            occupant.wait()
    line = str(err.value)
    ok = got == [free] * 4 and f"ROS_DOMAIN_ID {busy} is already in use" in line and "someone_elses_node" in line \
        and "\n" not in line
    record("launcher: a random lease on a domain someone uses without a lease", "handled" if ok else "unclear",
           f"leased {got} (busy {busy}); asked for it: {line}")
    assert ok, (got, busy, line)


# ------------------------------------------------------------------------------------------ bench ros, bags play
def test_latency_probe_with_the_node_stopped(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    """``robossm bench ros``'s probe measured on regardless when the node stopped answering (the figures
    then hold a silent gap); now it ends within 10 s naming the node."""
    from std_srvs.srv import Trigger

    from robossm_ros.data.bag_read import read_episode
    from robossm_ros.ros.latency_probe import probe

    from ..nodes.rosutil import TestNode

    ep = read_episode(str(prompt_bags[0]))
    frames = {"agentview": ep.agentview, "wrist": ep.wrist, "proprio": ep.proprio}
    with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
        node = launch.start("policy_node", params={"checkpoint": str(tiny_checkpoint),
                                                   "prompt_bags": [str(prompt_bags[0])], "mode": "lockstep"})
        with TestNode(launch.domain_id) as t:
            assert t.call(Trigger, "/policy_node/reset", timeout_s=180).success
        out: dict = {}

        def run():
            try:
                out["result"] = probe(launch.domain_id, frames, 20.0, 60.0, "lockstep", warmup_s=0.5,
                                      alive=node.alive)
            except RuntimeError as exc:
                out["error"] = str(exc)
            out["t"] = time.monotonic()

        th = threading.Thread(target=run, daemon=True)
        th.start()
        time.sleep(4.0)
        os.kill(node.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        th.join(90)
        took = out.get("t", time.monotonic()) - t0
    err = out.get("error", "")
    ok = "policy_node stalled: no diagnostics for" in err and took <= REPORT_S and not node.alive()
    record("bench ros: the probed policy_node SIGSTOPped", "handled" if ok else ("hang" if took > REPORT_S
                                                                                else "unclear"),
           f"after {took:.1f} s: {err or out.get('result')}")
    assert ok, (took, out)


_SUBSCRIBER = """
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState
rclpy.init()
n = rclpy.create_node("recording_robot")
q = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
for topic, kind in (("camera/agentview/image_raw", Image), ("camera/wrist/image_raw", Image),
                    ("joint_states", JointState), ("action", JointState)):
    n.create_subscription(kind, topic, lambda m: None, q)
print("up", flush=True)
rclpy.spin(n)
"""


def test_bags_play_to_a_stopped_subscriber(ros_install, tmp_path):
    """The subscriber SIGSTOPped while the bag plays: the player used to wait 5 s per topic for its
    acknowledgements (20 s) and then print "played" with exit code 0; now one deadline of 5 s, exit code 1
    and one line naming the topics and the subscriber."""
    with DomainLease() as lease:
        env = {**_env(ros_install), "ROS_DOMAIN_ID": str(lease.domain_id)}
        sub = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER], env=env, stdout=subprocess.PIPE, text=True)
        try:
            assert sub.stdout.readline().strip() == "up"
            err_path = tmp_path / "stderr.txt"
            with open(err_path, "w") as err:
                player = subprocess.Popen([str(resolve_executable("robossm", env)), "bags", "play", str(BAG)],
                                          env=env, stdout=subprocess.PIPE, stderr=err, text=True)
                assert _until(lambda: "playing " in err_path.read_text() or player.poll() is not None, 60)
                time.sleep(1.0)  # of the bag's 6 s
                os.kill(sub.pid, signal.SIGSTOP)
                t0 = time.monotonic()
                try:
                    player.wait(60)
                except subprocess.TimeoutExpired:
                    player.kill()
                    player.wait()
                took = time.monotonic() - t0
        finally:
            os.kill(sub.pid, signal.SIGCONT)
            sub.kill()
            sub.wait()
    errors = _errors(err_path.read_text())
    ok = (player.returncode == 1 and len(errors) == 1 and "not every subscriber acknowledged" in errors[0]
          and "/joint_states (subscribers /recording_robot)" in errors[0] and took < 6 + 5 + 5)
    record("bags play: the subscriber SIGSTOPped mid-play", "clear_error" if ok else "unclear",
           f"rc={player.returncode} {took:.1f} s after the stop: {errors}")
    assert ok, (player.returncode, took, err_path.read_text()[-2000:])


# ------------------------------------------------------------------------------------------ shutdown
def test_shutdown_bound(ros_install, tiny_checkpoint, prompt_bags, tmp_path):
    """The finding: policy_node logged "finalized (from active): exiting" and was still running 2 s later
    (Python's teardown). Now it is gone within FLUSH_S + EXIT_BOUND_S of its reply; a SIGSTOPped node
    stopped by the launcher exits cleanly (SIGCONT) instead of being killed after the 8 s grace."""
    from lifecycle_msgs.srv import ChangeState
    from std_srvs.srv import Trigger

    from ..nodes.rosutil import TestNode

    params = {"checkpoint": str(tiny_checkpoint), "prompt_bags": [str(prompt_bags[0])], "mode": "lockstep"}
    with Launcher(install=ros_install, log_dir=tmp_path / "logs") as launch:
        told = launch.start("policy_node", params=params, remaps={"__ns": "/told"})
        stopped = launch.start("policy_node", params=params, remaps={"__ns": "/stopped"})
        with TestNode(launch.domain_id) as t:
            for ns in ("told", "stopped"):
                assert t.call(Trigger, f"/{ns}/policy_node/reset", timeout_s=180).success
            req = ChangeState.Request()
            req.transition.label = "shutdown"
            assert t.call(ChangeState, "/told/policy_node/change_state", req, timeout_s=30).success
            t_reply = time.monotonic()
            try:
                told.proc.wait(30)
            except subprocess.TimeoutExpired:
                pass
            took = time.monotonic() - t_reply
        ok = (told.proc.returncode == 0 and took <= FLUSH_S + EXIT_BOUND_S
              and "finalized (from active)" in told.log_text())
        record("shutdown: policy_node told to shut down while active", "handled" if ok else "unclear",
               f"rc={told.proc.returncode}, gone {took:.2f} s after its reply (bound {FLUSH_S + EXIT_BOUND_S:g} s)")
        assert ok, (told.proc.returncode, took, told.log_text()[-1500:])
        os.kill(stopped.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        code = stopped.stop()
        took = time.monotonic() - t0
        ok = code == 0 and took <= 1.0 + EXIT_BOUND_S
        record("shutdown: a SIGSTOPped policy_node stopped by the launcher", "handled" if ok else "unclear",
               f"exit code {code} after {took:.2f} s")
        assert ok, (code, took)


_HANGING = """
import time
from rclpy.node import Node
from robossm_ros.nodes.spin import spin_node

class Hanging(Node):
    def __init__(self):
        super().__init__("hanging_node")
        self.finished = False
        self.create_timer(0.2, self.finish)

    def finish(self):
        self.finished = True
        print("finished", time.monotonic(), flush=True)

    def destroy_node(self):
        time.sleep(60)  # a clean-up that never returns (a DDS call, a driver)

spin_node(Hanging, "hanging_node", [])
"""


def test_a_node_whose_clean_up_hangs_is_ended(ros_install):
    with DomainLease() as lease:
        env = {**_env(ros_install), "ROS_DOMAIN_ID": str(lease.domain_id)}
        p = subprocess.Popen([sys.executable, "-c", _HANGING], env=env, stdout=subprocess.PIPE, text=True)
        try:
            line = p.stdout.readline().split()
            t_finished = float(line[1]) if line[:1] == ["finished"] else time.monotonic()
            p.wait(60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        took = time.monotonic() - t_finished
    ok = p.returncode == -signal.SIGALRM and took <= FLUSH_S + EXIT_BOUND_S + 0.5
    record("shutdown: a node whose clean-up hangs", "handled" if ok else "hang",
           f"exit {p.returncode} {took:.2f} s after it finished")
    assert ok, (p.returncode, took)
