"""Worker and node processes end with the process that started them.

A spawned pool worker outlives a parent that was killed (SIGTERM/SIGKILL skip the pool's shutdown)
and would go on writing into a dataset that a restarted run is filling too. Each worker watches its
parent and exits as soon as the parent is gone. The node processes of ``robossm eval --over-ros`` (the
launcher's) get both: SIGTERM from the kernel when the parent dies (:func:`pdeathsig_preexec`) and a
watcher on ``$ROBOSSM_PARENT_PID`` (:func:`die_with_parent_from_env`, started by ``spin_node``).
"""
from __future__ import annotations

import ctypes
import os
import signal
import threading
import time

PARENT_PID_VAR = "ROBOSSM_PARENT_PID"
"""Environment variable the launcher sets for each node process: the pid the node must not outlive."""


def die_with_parent(parent_pid: int, poll_s: float = 1.0, grace_s: float = 0.0) -> None:
    """Exit this process when ``parent_pid`` is no longer its parent (a pool initializer, or a node).

    Args:
        parent_pid: the pid whose death ends this process.
        poll_s: how often the parent is checked.
        grace_s: 0 exits at once (``os._exit(1)``); > 0 first sends this process SIGTERM (rclpy shuts
            down cleanly on it) and exits hard only if it is still running ``grace_s`` later.
    """
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        if grace_s > 0:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def die_with_parent_from_env(grace_s: float = 5.0) -> int | None:
    """:func:`die_with_parent` for the pid in ``$ROBOSSM_PARENT_PID`` (set by the launcher); returns it."""
    text = os.environ.get(PARENT_PID_VAR, "").strip()
    if not text.isdigit():
        return None
    die_with_parent(int(text), poll_s=0.5, grace_s=grace_s)
    return int(text)


_PR_SET_PDEATHSIG = 1
_prctl = None


def pdeathsig_preexec(sig: int = signal.SIGTERM):
    """A ``preexec_fn`` for subprocess.Popen: the child gets ``sig`` when the thread that forked it dies
    (Linux prctl PR_SET_PDEATHSIG), and exits at once if its parent is already gone. None off Linux.

    Only use it from a thread that lives as long as the child should (the kernel ties the signal to the
    forking *thread*); :func:`die_with_parent_from_env` in the child is the process-level backstop.
    """
    global _prctl
    if _prctl is None:
        try:
            _prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not after the fork
        except (OSError, AttributeError):
            _prctl = False
    if not _prctl:
        return None
    prctl, parent = _prctl, os.getpid()

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return preexec
