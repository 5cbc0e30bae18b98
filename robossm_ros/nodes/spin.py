"""The one ``main`` body every node executable shares: --help, init, spin, clean shutdown (Jazzy style)."""
from __future__ import annotations

import atexit
import ctypes
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

try:  # rclpy >= 7.1.4 (Jazzy) and the Kilted-era wheels
    from rclpy.experimental import EventsExecutor
except ImportError:  # an older rclpy: node_executor() falls back to the single-threaded one
    EventsExecutor = None
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from robossm_ros.nodes.discovery import default_local_discovery
from robossm_ros.nodes.params import override_parse_problem
from robossm_ros.workers import die_with_parent_from_env

FLUSH_S = 0.5
"""After a node finishes itself (a lifecycle shutdown), how long it keeps spinning so that the reply to
the request that finished it reaches the caller before the process exits."""
EXIT_BOUND_S = 2.0
"""From the end of the spin (after :data:`FLUSH_S`, Ctrl-C, SIGTERM, a start-up error) to the end of the
process, at most. The node is destroyed, rclpy shut down and the atexit handlers run (torch's shuts its
compile workers down), then the process ends with ``os._exit``: Python's own teardown is skipped, which
collects every module's objects (torch, numba, LIBERO) and took seconds on a loaded machine after the node
had logged "finalized ... exiting". A clean-up that hangs (a DDS call that never returns) is cut at this
bound by SIGALRM, whose default action ends the process."""


def node_executor(context=None):
    """The executor a node spins on, from its main thread with ``spin_once``: rclpy's EventsExecutor;
    SingleThreadedExecutor where this rclpy lacks it or cannot start it (it enables faulthandler, which
    needs a stderr with a file descriptor).

    The single-threaded executor rebuilds, in Python, a wait set of every entity on each wake-up (~35 for
    policy_node: its services, the QoS event handlers of its topics, the subscriptions): 0.15-0.6 ms a wake-up
    on a loaded 2-core machine, two to three wake-ups per observation; the events executor runs each callback
    from its DDS event. Not for a background thread: its ``spin()`` there hung once the main thread published
    to a topic that node subscribes to.
    """
    if EventsExecutor is not None:
        try:
            return EventsExecutor(context=context)
        except (OSError, ValueError):  # io.UnsupportedOperation: sys.stderr has no fileno (faulthandler)
            pass
    return SingleThreadedExecutor(context=context)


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

    Once the node was being made, this never returns: the process exits with the code below within
    :data:`EXIT_BOUND_S` of the end of the spin. It returns for ``--help`` and when rcl refuses the ROS
    arguments (nothing started).

    Returns (exit code):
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
    code = 0
    try:
        node = make_node()
        executor = node_executor()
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
        code = 2
    except Exception:  # a bug: its traceback, and the exit code Python gives an uncaught exception
        traceback.print_exc()
        code = 1
    finally:
        bound_exit(EXIT_BOUND_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    exit_now(code)


def bound_exit(seconds: float) -> None:
    """End this process by SIGALRM (its default action) if it still runs ``seconds`` from now (main thread only)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, seconds)


def exit_now(code: int) -> None:
    """Run the atexit handlers, flush what was printed and end the process with ``code``, skipping the rest
    of Python's teardown."""
    try:
        atexit._run_exitfuncs()  # what sys.exit would run first (child processes of torch, multiprocessing)
    except Exception:  # noqa: BLE001 - they print their own errors; the exit goes on
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    try:
        ctypes.CDLL(None).fflush(None)  # C stdio: rcutils' console logging
    except (OSError, AttributeError):
        pass
    os._exit(code)
