"""The DDP rendezvous (torchrun --standalone, then the trainer's process group) sends nothing off loopback.

torch's TCPStore connects over IPv6 and names each peer with getnameinfo(): 127.0.0.1 becomes
::ffff:127.0.0.1, which /etc/hosts never lists, so glibc asks the DNS server for 1.0.0.127.in-addr.arpa
(two PTR queries per connection, ~16 per DDP test run). tests/conftest.py stops the resolver from sending
(RES_OPTIONS attempts:0); this test runs the rendezvous under strace and reads every address the
processes connect or send to.
"""
from __future__ import annotations

import ipaddress
import os
import re
import shutil
import subprocess
import sys

import pytest

SYSCALLS = "trace=connect,sendto,sendmsg,sendmmsg"
_ADDRESS = re.compile(r'inet_addr\("([^"]+)"\)|inet_pton\(AF_INET6, "([^"]+)"')

_WORKER = """
import torch
import torch.distributed as dist
from robossm_ros.train.trainer import _dist

rank, world = _dist()
t = torch.ones(1)
dist.all_reduce(t)
assert t.item() == world, t
dist.destroy_process_group()
"""


def off_loopback(strace_log: str) -> list[str]:
    """The lines of an ``strace -e trace=connect,sendto,...`` log whose address is not a loopback one."""
    bad = []
    for line in strace_log.splitlines():
        for v4, v6 in _ADDRESS.findall(line):
            ip = ipaddress.ip_address(v4 or v6)
            mapped = getattr(ip, "ipv4_mapped", None)
            if not (ip.is_loopback or (mapped is not None and mapped.is_loopback)):
                bad.append(line.strip())
    return bad


def test_off_loopback_reads_strace_addresses():
    log = ('12 connect(14, {sa_family=AF_INET, sin_port=htons(53), sin_addr=inet_addr("10.255.255.53")}, 16) = 0\n'
           '12 connect(15, {sa_family=AF_INET, sin_port=htons(29500), sin_addr=inet_addr("127.0.0.1")}, 16) = 0\n'
           '12 connect(16, {sa_family=AF_INET6, sin6_port=htons(1), sin6_flowinfo=htonl(0), '
           'inet_pton(AF_INET6, "::ffff:127.0.0.1", &sin6_addr), sin6_scope_id=0}, 28) = 0\n'
           '12 sendto(17, "x", 1, 0, {sa_family=AF_INET6, sin6_port=htons(53), '
           'inet_pton(AF_INET6, "fd00::1", &sin6_addr)}, 28) = 1\n'
           '12 connect(3, {sa_family=AF_UNIX, sun_path="/run/x"}, 110) = 0\n')
    bad = off_loopback(log)
    assert len(bad) == 2 and "10.255.255.53" in bad[0] and "fd00::1" in bad[1]


def test_ddp_rendezvous_stays_on_loopback(tmp_path):
    strace = shutil.which("strace")
    if strace is None:
        pytest.skip("strace is not installed (.ci/setup.sh installs it): it reads the addresses sent to")
    can = subprocess.run([strace, "-f", "-qq", "-e", SYSCALLS, "true"], capture_output=True, text=True, timeout=60)
    if can.returncode != 0:  # e.g. a container that forbids ptrace
        pytest.skip(f"strace cannot trace here: {can.stderr.strip()[:200]}")
    worker = tmp_path / "worker.py"
    worker.write_text(_WORKER)
    log = tmp_path / "strace.log"
    cmd = [strace, "-f", "-qq", "--seccomp-bpf", "-e", SYSCALLS, "-o", str(log),
           sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", str(worker)]
    r = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    text = log.read_text()
    assert "127.0.0.1" in text, "strace saw no loopback traffic: it did not trace the rendezvous"
    bad = off_loopback(text)
    assert not bad, f"{len(bad)} sends off loopback, e.g.:\n" + "\n".join(bad[:5])
