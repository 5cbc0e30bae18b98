"""Simulator worker processes end with the process that started them.

A spawned pool worker outlives a parent that was killed (SIGTERM/SIGKILL skip the pool's shutdown)
and would go on writing into a dataset that a restarted run is filling too. Each worker watches its
parent and exits as soon as the parent is gone.
"""
from __future__ import annotations

import os
import threading
import time


def die_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """Pool initializer: exit this process when ``parent_pid`` is no longer its parent."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()
