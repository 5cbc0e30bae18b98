"""The one ``main`` body every node executable shares: --help, init, spin, clean shutdown (Jazzy style)."""
from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from robossm_ros.nodes.discovery import default_local_discovery
from robossm_ros.nodes.params import override_parse_problem
from robossm_ros.workers import die_with_parent_from_env

FLUSH_S = 0.5
"""After a node finishes itself (a lifecycle shutdown), how long it keeps spinning so that the reply to
the request that finished it reaches the caller before the process exits."""


def wants_help(args: list[str] | None) -> bool:
    """``-h`` / ``--help`` among the program's own arguments (before ``--ros-args``, which are ROS's)."""
    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    return any(a in ("-h", "--help") for a in argv)


def spin_node(make_node, name: str, args: list[str] | None = None,
              startup_errors: tuple[type[BaseException], ...] = (ValueError,),
              usage: Callable[[], str] | None = None, parameter_types: Mapping[str, str] | None = None) -> int:
    """Create the node with ``make_node()``, spin it until Ctrl-C / shutdown, always clean up.

    ``name -h`` / ``--help`` prints ``usage()`` and returns 0 before anything starts (no DDS). ROS
    arguments (``--ros-args -p ... --params-file ... -r ...``) are rclpy's, as under ``ros2 run``. A node
    with a true ``finished`` attribute (a lifecycle node that reached finalized) ends the spin.

    Args:
        parameter_types: the node's parameter name -> its rcl_interfaces/ParameterType name, for the message
            when rcl cannot parse an override (``-p prompt_bags:=[a,1]``).

    Returns:
        0 on a normal stop (or --help); 2 when start-up failed with one of ``startup_errors`` (bad
        parameters, checkpoint or bags), an rclpy ParameterException (a parameter of the wrong type, or
        unset) or rcl's refusal of the ROS arguments (RCLError), after printing ``name: message`` to stderr.
    """
    if usage is not None and wants_help(args):
        print(usage())
        return 0
    die_with_parent_from_env()  # started by the launcher: end with the process that started us
    default_local_discovery()  # DDS on loopback unless the user set a discovery range
    node = None
    try:
        rclpy.init(args=args)
    except _rclpy.RCLError as exc:  # e.g. `-p prompt_bags:=[a,1]`: a mixed list rcl does not parse
        print(f"{name}: {override_parse_problem(str(exc), parameter_types or {})}", file=sys.stderr)
        return 2
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=0.5)
        end = time.monotonic() + FLUSH_S
        while rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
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
