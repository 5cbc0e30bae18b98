"""Liveness of the nodes a harness drives: heartbeat ages, progress, process state (ROS-free).

A node proves it is alive by a periodic message: both nodes publish ``diagnostics`` every second
(policy_node every ``diagnostics_period_s``, sim_bridge_node at 1 Hz), from the same executor that
answers observations and services, so a node that stops sending them cannot answer anything either.
:class:`Heartbeats` keeps when each node was last heard and the last progress it reported (the bridge's
episode and step); one not heard for ``stall_s``, or whose progress has not changed for ``progress_s``
while it is heard, is stalled. :func:`process_state` then says whether its process is stopped (SIGSTOP, a
debugger) or runs with its executor blocked.

Used by ``robossm eval --over-ros`` (:mod:`robossm_ros.ros.orchestrator`) and the latency probe.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STALL_S = 5.0
"""Default: a node silent for this long is stalled (five missed diagnostics periods of 1 s)."""
PROGRESS_FACTOR = 3.0
"""An episode whose step has not advanced for this many ``stall_s`` while both nodes are heard is stalled."""

_STATES = {"T": "stopped (SIGSTOP or job control; SIGCONT resumes it)", "t": "stopped by a debugger",
           "D": "waiting in uninterruptible I/O", "Z": "exited, not yet reaped", "X": "exited"}


def process_state(pid: int) -> str:
    """The state letter of process ``pid`` in /proc/<pid>/stat (R, S, D, T, t, Z, ...); "" when it is gone."""
    try:
        stat = Path(f"/proc/{int(pid)}/stat").read_text()
    except OSError:
        return ""
    return stat.rsplit(")", 1)[-1].split()[0]


def describe_process(pid: int) -> str:
    """"its process 123 is stopped (SIGSTOP ...)" / "its process 123 runs (state S): its executor is blocked"."""
    state = process_state(pid)
    if not state:
        return f"its process {pid} is gone"
    if state in _STATES:
        return f"its process {pid} is {_STATES[state]}"
    return f"its process {pid} runs (state {state}): its executor is blocked or starved"


def is_stopped(pid: int) -> bool:
    return process_state(pid) in ("T", "t")


@dataclass
class Stall:
    """One stalled node: ``kind`` "silent" (no heartbeat for ``age_s``) or "no progress" (heard, but its
    progress, e.g. the bridge's step, unchanged for ``age_s``)."""

    name: str
    kind: str
    age_s: float
    progress: Any = None

    def line(self) -> str:
        if self.kind == "silent":
            return f"{self.name} stalled: no diagnostics for {self.age_s:.1f} s"
        return f"{self.name} stalled: no progress for {self.age_s:.1f} s (at {self.progress})"


class Stalled(RuntimeError):
    """A driven node stalled; the message is one line naming it and what was seen.

    Attributes:
        node: the stalled node's name.
        kind: "silent", "no progress" or "stopped" (its process stopped while no heartbeat was expected).
    """

    def __init__(self, node: str, kind: str, line: str):
        super().__init__(line)
        self.node, self.kind = node, kind


class Heartbeats:
    """When each of ``names`` was last heard, and when its progress last changed.

    Args:
        names: the nodes to watch (the part of a diagnostics status name before ": ").
        stall_s: a node not heard for this long is stalled.
        progress_s: a node heard but whose progress has not changed for this long is stalled (None: no
            progress bound).
        clock: monotonic seconds.

    Nothing is stalled until :meth:`arm` (start-up may legitimately block a node's executor: loading a
    checkpoint, building a simulator); ages count from the later of the arm time and the last beat.
    """

    def __init__(self, names: Iterable[str], stall_s: float = STALL_S, progress_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.names = tuple(names)
        self.stall_s, self.progress_s, self.clock = float(stall_s), progress_s, clock
        self.heard: dict[str, float] = {}
        self.progress: dict[str, Any] = {}
        self.progress_at: dict[str, float] = {}
        self.last: dict[str, dict] = {}  # the last values each node reported
        self.armed_at: float | None = None

    def arm(self) -> None:
        """Start watching (again): ages and progress count from now at the earliest."""
        self.armed_at = self.clock()

    def disarm(self) -> None:
        self.armed_at = None

    def beat(self, name: str, progress: Any = None, values: dict | None = None) -> None:
        """``name`` was heard now; ``progress`` (optional) is what it reports having done so far."""
        now = self.clock()
        self.heard[name] = now
        if values is not None:
            self.last[name] = values
        if progress is not None and (name not in self.progress or self.progress[name] != progress):
            self.progress[name], self.progress_at[name] = progress, now

    def stalled(self) -> Stall | None:
        """The first stalled node (silent ones before ones without progress), or None."""
        if self.armed_at is None:
            return None
        now = self.clock()
        for name in self.names:
            age = now - max(self.heard.get(name, self.armed_at), self.armed_at)
            if age > self.stall_s:
                return Stall(name, "silent", age)
        if self.progress_s is not None:
            for name in self.names:
                if name in self.progress_at:
                    age = now - max(self.progress_at[name], self.armed_at)
                    if age > self.progress_s:
                        return Stall(name, "no progress", age, self.progress[name])
        return None
