"""The one ``main`` body every node executable shares: init, spin, clean shutdown (Jazzy style)."""
from __future__ import annotations

import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

from robossm_ros.nodes.launcher import default_local_discovery
from robossm_ros.workers import die_with_parent_from_env


def spin_node(make_node, name: str, args: list[str] | None = None,
              startup_errors: tuple[type[BaseException], ...] = (ValueError,)) -> int:
    """Create the node with ``make_node()``, spin it until Ctrl-C / shutdown, always clean up.

    Returns:
        0 on a normal stop; 2 when start-up failed with one of ``startup_errors`` (bad parameters,
        checkpoint or bags) or an rclpy ParameterException (a parameter of the wrong type, or unset),
        after printing ``name: message`` to stderr.
    """
    die_with_parent_from_env()  # started by the launcher: end with the process that started us
    default_local_discovery()  # DDS on loopback unless the user set a discovery range
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (*startup_errors, ParameterException) as exc:  # ParameterException: a mistyped or unset parameter
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
