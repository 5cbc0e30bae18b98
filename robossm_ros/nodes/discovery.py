"""Where DDS looks for peers: loopback unless the user chose otherwise (ROS-free, unit-tested)."""
from __future__ import annotations

import os

DISCOVERY_RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
"""What rcl reads at ``rclpy.init`` (``ROS_LOCALHOST_ONLY`` is ignored by the PyPI wheels)."""


def default_local_discovery(env: dict[str, str] | None = None) -> str:
    """Confine DDS discovery to loopback unless the user chose a range: call before ``rclpy.init``.

    Every process of this package that initialises rclpy itself (the node executables through
    :mod:`robossm_ros.nodes.spin`, the parent of ``robossm eval --over-ros``, ``robossm bags play``,
    the latency probe) calls this first: when ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is unset or empty it
    becomes ``LOCALHOST`` (rcl reads it at ``rclpy.init``); a value the user set (``SUBNET`` to reach
    other machines, ``OFF``, ...) is kept.

    Args:
        env: the environment to update (default ``os.environ``, which is what rcl reads).

    Returns:
        the effective range.
    """
    env = os.environ if env is None else env
    if not env.get(DISCOVERY_RANGE_VAR, "").strip():
        env[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    return env[DISCOVERY_RANGE_VAR]
