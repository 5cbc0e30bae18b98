"""Who else uses a ROS_DOMAIN_ID on this host, before a run starts nodes on it (ROS-free at import).

Nodes are driven by fixed names (``/policy_node/change_state``): a second run on a domain already in
use would drive the first run's nodes, and the first run would drive the second's. Discovery alone is
a slow way to find out (here a new participant saw an existing node after 0.1-3 s), so the check reads
the host's sockets instead, which is immediate: every Fast DDS participant of domain D binds the UDP
ports of its participant index i (Fast DDS's default port mapping, which rmw_fastrtps keeps),
``7400 + 250 D + 10 + 2 i`` (discovery) and the next one (user data); with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` even the shared-memory-only profiles bind them. A process
holding such a pair is a participant of D; this process's own participants do not count. Only when
some are found (or when the discovery range reaches other machines, whose participants no local socket
shows) does :func:`check_domain_free` join the domain for a short discovery window, to name their ROS
nodes in its refusal.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from robossm_ros.nodes.discovery import DISCOVERY_RANGE_VAR, default_local_discovery

PORT_BASE, DOMAIN_GAIN, PARTICIPANT_GAIN, DISCOVERY_OFFSET = 7400, 250, 2, 10
MAX_PARTICIPANTS = 120  # participant indices per domain (250 ports / 2)
NAMING_WINDOW_S = 3.0
"""How long the refusal waits for discovery to name the nodes of the participants found."""


class DomainInUse(RuntimeError):
    """A domain has other participants; the message is one line naming the domain and them."""


@dataclass(frozen=True)
class DomainUser:
    """A process of this host holding a participant's ports of the domain (pid None: not visible to us)."""

    pid: int | None
    command: str
    participant: int  # the participant index i of its ports

    def describe(self) -> str:
        if self.pid is None:
            return f"a process of another user ({self.command})"
        return f"pid {self.pid} {self.command}"


def discovery_ports(domain_id: int) -> dict[int, int]:
    """Participant discovery port -> participant index, for ``domain_id``."""
    base = PORT_BASE + DOMAIN_GAIN * int(domain_id) + DISCOVERY_OFFSET
    return {base + PARTICIPANT_GAIN * i: i for i in range(MAX_PARTICIPANTS) if base + PARTICIPANT_GAIN * i + 1 <= 65535}


def _bound_udp_ports() -> dict[int, set[int]]:
    """Local UDP port -> socket inodes bound to it (IPv4 and IPv6)."""
    out: dict[int, set[int]] = {}
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 9:
                out.setdefault(int(f[1].rsplit(":", 1)[1], 16), set()).add(int(f[9]))
    return out


def _socket_owners(inodes: set[int]) -> dict[int, int]:
    """Socket inode -> pid of a process holding it, for the processes we may look into."""
    want = {f"socket:[{i}]": i for i in inodes}
    owners: dict[int, int] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                try:
                    target = os.readlink(fd)
                except OSError:
                    continue
                if target in want:
                    owners.setdefault(want[target], int(proc.name))
        except OSError:
            continue
    return owners


def _command(pid: int) -> str:
    """The program a process runs (python scripts by the script's name) and its ROS name remaps."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "?"
    argv = [a for a in argv if a]
    if not argv:
        return "?"
    prog = Path(argv[0]).name
    if prog.startswith("python") and len(argv) > 1:
        prog = f"{prog} {argv[1] if argv[1].startswith('-') else Path(argv[1]).name}"
    remaps = [a for a in argv if a.startswith(("__ns:=", "__node:="))]
    return prog + (f" ({', '.join(remaps)})" if remaps else "")


def participants_on_host(domain_id: int, exclude_pid: int | None = None) -> list[DomainUser]:
    """The processes of this host that hold a participant of ``domain_id`` (both ports of an index bound
    by one process; a lone bound port is some other program's socket), except ``exclude_pid``
    (default: this process)."""
    exclude_pid = os.getpid() if exclude_pid is None else exclude_pid
    bound = _bound_udp_ports()
    pairs = {port: idx for port, idx in discovery_ports(domain_id).items() if port in bound and port + 1 in bound}
    if not pairs:
        return []
    owners = _socket_owners({i for p in pairs for i in bound[p] | bound[p + 1]})
    users = []
    for port, idx in sorted(pairs.items()):
        a, b = ({owners.get(i) for i in bound[q]} for q in (port, port + 1))
        common = (a & b) - {None}
        if common:
            pid = min(common)
        elif None in a and None in b:  # both held by processes we may not look into: assume one participant
            pid = None
        else:  # two different processes' sockets
            continue
        if pid == exclude_pid:
            continue
        users.append(DomainUser(pid, _command(pid) if pid is not None else f"ports {port}/{port + 1}", idx))
    return users


def discovered_nodes(domain_id: int, window_s: float, enough: int = 1 << 30) -> list[str]:
    """Join ``domain_id`` for up to ``window_s`` and return the ROS nodes discovery shows (this check's own
    node left out); returns early once ``enough`` are seen."""
    # deferred: rclpy, only when a domain is found in use (the launcher loads without ROS)
    import rclpy

    ctx = rclpy.Context()
    default_local_discovery()
    rclpy.init(context=ctx, domain_id=int(domain_id))
    me = f"robossm_domain_check_{os.getpid()}"
    node = rclpy.create_node(me, context=ctx)
    names: list[str] = []
    try:
        deadline = time.monotonic() + window_s
        while time.monotonic() < deadline:
            names = sorted({(ns.rstrip("/") + "/" + n) for n, ns in node.get_node_names_and_namespaces() if n != me})
            if len(names) >= enough:
                break
            time.sleep(0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return names


def check_domain_free(domain_id: int, naming_window_s: float = NAMING_WINDOW_S) -> None:
    """Raise :class:`DomainInUse` (one line naming the domain, the processes and their nodes) when another
    participant uses ``domain_id``."""
    users = participants_on_host(domain_id)
    local = os.environ.get(DISCOVERY_RANGE_VAR, "LOCALHOST").strip().upper() in ("", "LOCALHOST")
    if not users and local:
        return
    nodes = discovered_nodes(domain_id, naming_window_s, enough=max(1, len(users)))
    if not users and not nodes:
        return
    who = ", ".join(u.describe() for u in users) if users else "participants on other machines"
    raise DomainInUse(f"ROS_DOMAIN_ID {domain_id} is already in use: {who}"
                      + (f"; nodes {', '.join(nodes)}" if nodes else "; their nodes were not discovered within "
                         f"{naming_window_s:g} s"))
