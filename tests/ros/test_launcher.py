"""The ROS-free launcher: environment, domain leases, executable resolution like `ros2 run`."""
from __future__ import annotations

import subprocess
import sys

import pytest

from robossm_ros.ros import launcher
from robossm_ros.ros.launcher import DomainLease, ros_args, ros_environment


def test_launcher_is_ros_free_at_import():
    code = ("import sys, robossm_ros.ros.launcher, robossm_ros.ros.eval_over_ros, robossm_ros.bench.ros_latency\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', 'std_msgs')]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_environment_keeps_dds_on_loopback(tmp_path):
    base = {"ROS_LOCALHOST_ONLY": "1", "AMENT_PREFIX_PATH": "/opt/x", "PATH": "/bin"}
    env = ros_environment(42, base=base)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_DOMAIN_ID"] == "42" and "ROS_LOCALHOST_ONLY" not in env
    assert env["AMENT_PREFIX_PATH"].split(":") == ["/opt/x", sys.prefix]
    with pytest.raises(FileNotFoundError, match="not a colcon install"):
        ros_environment(1, install=tmp_path, base=base)


def test_domain_leases_are_exclusive():
    with DomainLease() as a:
        with pytest.raises(RuntimeError, match="no free ROS_DOMAIN_ID"):
            DomainLease(a.domain_id)
        with DomainLease() as b:
            assert b.domain_id != a.domain_id and 1 <= b.domain_id <= 101
    with DomainLease(a.domain_id):  # released on exit
        pass


def test_ros_args_quotes_yaml_values():
    args = ros_args("n", params={"prompt_bags": ["a b", "c"], "gamma": 0.5, "mode": "lockstep"},
                    remaps={"action": "/robot/action"})
    assert args[:3] == ["--ros-args", "-r", "__node:=n"]
    assert "action:=/robot/action" in args
    assert "prompt_bags:=[a b, c]" in args and "gamma:=0.5" in args


@pytest.mark.ros
def test_resolves_installed_executables_like_ros2_run(ros_install):
    env = ros_environment(0, ros_install)
    for exe in ("policy_node", "sim_bridge_node", "robossm"):
        path = launcher.resolve_executable(exe, env)
        assert path == launcher.package_prefix(ros_install) / "lib" / "robossm_ros" / exe
    with pytest.raises(FileNotFoundError, match="no executable 'nope'"):
        launcher.resolve_executable("nope", env)
    with pytest.raises(FileNotFoundError, match="not found on AMENT_PREFIX_PATH"):
        launcher.resolve_executable("policy_node", {"AMENT_PREFIX_PATH": "/nonexistent"})


_PARENT = r'''
import os, subprocess, sys, time
from robossm_ros.ros.launcher import NodeProcess
how, log = sys.argv[1], sys.argv[2]
if how == "pdeathsig":  # what the launcher does: the kernel signals the child when we die
    p = NodeProcess([sys.executable, "-c", "import time; time.sleep(120)"], dict(os.environ), log, "sleeper")
    pid = p.pid
else:  # only the watcher spin_node starts from $ROBOSSM_PARENT_PID (no prctl)
    code = ("import time\nfrom robossm_ros.workers import die_with_parent_from_env\n"
            "assert die_with_parent_from_env(grace_s=1.0) is not None\ntime.sleep(120)\n")
    pid = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "ROBOSSM_PARENT_PID": str(os.getpid())},
                           start_new_session=True).pid
print(pid, flush=True)
time.sleep(120)
'''


@pytest.mark.parametrize("how", ["pdeathsig", "watcher"])
def test_node_processes_die_with_a_killed_parent(how, tmp_path):
    """`robossm eval --over-ros` killed by SIGKILL left both nodes running under PID 1 (issue 12)."""
    import os
    import signal
    import time

    parent = subprocess.Popen([sys.executable, "-c", _PARENT, how, str(tmp_path / "log")], stdout=subprocess.PIPE,
                              text=True)
    child = int(parent.stdout.readline())
    time.sleep(0.5)
    os.kill(child, 0)  # running
    parent.kill()
    parent.wait(10)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
            with open(f"/proc/{child}/stat") as f:  # a zombie waiting for init to reap it is gone too
                if f.read().split(")")[-1].split()[0] == "Z":
                    break
        except (ProcessLookupError, FileNotFoundError):
            break
        time.sleep(0.1)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail(f"child {child} outlived its SIGKILLed parent ({how})")
