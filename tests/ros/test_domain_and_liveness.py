"""The rules under the liveness and shared-domain checks, without nodes: heartbeat ages, process states,
who holds a domain's ports (issue 33)."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from robossm_ros.ros import launcher
from robossm_ros.ros.domain_users import DomainInUse, check_domain_free, discovery_ports, participants_on_host
from robossm_ros.ros.liveness import Heartbeats, describe_process, is_stopped, process_state


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_heartbeats_age_from_the_later_of_arm_and_beat():
    clock = Clock()
    hb = Heartbeats(["policy_node", "sim_bridge_node"], stall_s=5.0, progress_s=15.0, clock=clock)
    clock.t += 60
    assert hb.stalled() is None  # not armed: start-up may block a node's executor
    hb.arm()
    clock.t += 4.9
    assert hb.stalled() is None
    hb.beat("policy_node")
    clock.t += 0.2
    s = hb.stalled()
    assert s.name == "sim_bridge_node" and s.kind == "silent" and s.age_s == pytest.approx(5.1)
    assert s.line() == "sim_bridge_node stalled: no diagnostics for 5.1 s"
    hb.beat("sim_bridge_node", ("0", "3"))
    assert hb.stalled() is None
    for _ in range(16):  # heard every second, the step stuck at 3
        clock.t += 1.0
        hb.beat("policy_node")
        hb.beat("sim_bridge_node", ("0", "3"))
    s = hb.stalled()
    assert s.name == "sim_bridge_node" and s.kind == "no progress" and s.progress == ("0", "3")
    hb.beat("sim_bridge_node", ("0", "4"))
    assert hb.stalled() is None
    hb.disarm()
    clock.t += 100
    assert hb.stalled() is None


def test_process_states(tmp_path):
    assert process_state(os.getpid()) in ("R", "S")
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        os.kill(child.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 5
        while not is_stopped(child.pid) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert is_stopped(child.pid)
        assert "is stopped (SIGSTOP" in describe_process(child.pid)
    finally:
        child.kill()
        child.wait()
    assert process_state(child.pid) == "" and describe_process(child.pid).endswith("is gone")


_BIND = """
import socket, sys, time
socks = []
for port in map(int, sys.argv[1:]):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", port)); socks.append(s)
print("bound", flush=True)
time.sleep(60)
"""


def _binder(*ports):
    p = subprocess.Popen([sys.executable, "-c", _BIND, *map(str, ports)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "bound"
    return p


def test_a_domain_is_in_use_when_a_process_holds_a_participant_port_pair():
    with launcher.DomainLease() as lease:  # an id nobody else takes meanwhile
        d = lease.domain_id
        ports = sorted(discovery_ports(d))
        assert ports[:2] == [7400 + 250 * d + 10, 7400 + 250 * d + 12]
        assert participants_on_host(d) == []
        lone = _binder(ports[3])  # one port only: some program's socket, not a participant
        pair = None
        try:
            assert participants_on_host(d) == []
            pair = _binder(ports[3] + 1)  # the user-data port by another process: still no pair of one process
            assert participants_on_host(d) == []
            pair.kill()
            pair.wait()
            pair = _binder(ports[5], ports[5] + 1)
            users = participants_on_host(d)
            assert [(u.pid, u.participant) for u in users] == [(pair.pid, 5)]
            assert users[0].command.startswith("python") and "-c" in users[0].command
            with pytest.raises(DomainInUse, match=rf"^ROS_DOMAIN_ID {d} is already in use: pid {pair.pid} python"):
                check_domain_free(d, naming_window_s=0.5)
            # this process's own sockets are not somebody else's
            own = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            own2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            own.bind(("127.0.0.1", ports[7]))
            own2.bind(("127.0.0.1", ports[7] + 1))
            try:
                assert [u.participant for u in participants_on_host(d)] == [5]
            finally:
                own.close()
                own2.close()
        finally:
            for p in (lone, pair):
                if p is not None:
                    p.kill()
                    p.wait()


def test_a_lease_skips_a_domain_in_use_and_refuses_it_when_asked_for(tmp_path, monkeypatch):
    with launcher.DomainLease() as a, launcher.DomainLease() as b:  # two ids held here, used by nobody
        busy, free = a.domain_id, b.domain_id
        monkeypatch.setattr(launcher, "_LOCK_DIR", tmp_path / "locks")  # leases of our own for the two ids
        port = min(discovery_ports(busy))
        occupant = _binder(port, port + 1)
        try:
            monkeypatch.setattr(launcher, "DOMAIN_IDS", [busy, free])
            for _ in range(5):  # random order: each time the busy one is skipped
                with launcher.DomainLease() as lease:
                    assert lease.domain_id == free
            monkeypatch.setattr(launcher, "DOMAIN_IDS", [busy])
            with pytest.raises(RuntimeError, match=rf"no free ROS_DOMAIN_ID among ids {busy}-{busy} \(1 in use"):
                launcher.DomainLease()
            with pytest.raises(DomainInUse, match=rf"ROS_DOMAIN_ID {busy} is already in use: pid {occupant.pid}"):
                launcher.DomainLease(busy)
            with launcher.DomainLease(free) as lease:  # asked for, and free
                assert lease.domain_id == free
        finally:
            occupant.kill()
            occupant.wait()
        with launcher.DomainLease(busy) as lease:  # its lock was given back when refused; now nobody uses it
            assert lease.domain_id == busy
