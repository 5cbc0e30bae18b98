"""``robossm bags play PATH``: publish a demonstration bag onto the live topics, with its timing.

There is no ``ros2 bag play`` on this machine (rosbag2_py is not on PyPI), so this is the way to
replay a demo bag as a prompt over a topic (policy_node's live recording) or to drive a node with
recorded data. What it does:

- reads the bag with ``rosbags`` and publishes each message's *raw CDR bytes* as stored, so the
  subscribers get exactly what was recorded (header stamps included: the stamps are the bag's);
- publishes the four streams of the wire contract (two cameras, joint_states, action) onto the
  contract's *relative* names, so ``--ros-args -r __ns:=/robot`` or ``-r action:=...`` apply; a bag
  recorded elsewhere is read through ``--topic ROLE=TOPIC`` like ``robossm bags inspect``. The
  demo_info topic (a custom type, bags only) is not published;
- waits until every topic has a subscriber (``--wait-timeout``), because a new publisher's first
  messages are lost until DDS discovery has matched it;
- keeps the original spacing of the messages (bag receive times), scaled by ``--rate``;
- with reliable QoS, waits at most ``ACK_TIMEOUT_S`` in all for every subscriber to acknowledge every
  message, and fails naming the topics and their subscribers when one did not (a subscriber that is
  stopped or stalled may have missed messages: a prompt recorded from them would be short).

Entry points: ``main(argv)`` (what ``robossm bags play`` calls with the arguments after ``play``)
and ``register_play(parser)`` + ``play(args)`` for an argparse tree.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_messages import read_raw_messages
from robossm_ros.data.contract import REQUIRED_ROLES, TopicMap, load_contract
from robossm_ros.nodes.discovery import default_local_discovery

ACK_TIMEOUT_S = 5.0
"""Reliable playback: how long, in all, the player waits for its subscribers' acknowledgements at the end."""


def register_play(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the player's arguments to ``parser`` and set ``func=play``."""
    parser.add_argument("path", metavar="PATH", help="a bag directory (or its .mcap file)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed factor (2 = twice as fast; default 1: original timing)")
    parser.add_argument("--topic", action="append", default=[], metavar="ROLE=TOPIC",
                        help="the bag's topic of a role, for bags recorded with other names "
                             "(roles: agentview_image, wrist_image, joint_states, action, namespace)")
    parser.add_argument("--roles", nargs="+", choices=REQUIRED_ROLES, default=list(REQUIRED_ROLES),
                        help="which streams to publish (default: all four)")
    parser.add_argument("--qos", choices=("reliable", "sensor"), default="reliable",
                        help="reliable (default; also matches best-effort subscribers) or sensor-data QoS")
    parser.add_argument("--wait-timeout", type=float, default=10.0,
                        help="seconds to wait for a subscriber on every topic before failing "
                             "(0: do not wait)")
    parser.add_argument("--start-delay", type=float, default=0.0,
                        help="extra seconds to wait after subscribers matched")
    parser.add_argument("--node-name", default="bag_player", help="ROS node name")
    parser.set_defaults(func=play)
    return parser


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def main(argv: list[str] | None = None) -> int:
    """``robossm bags play`` / ``python -m robossm_ros.nodes.bag_player``; returns an exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, ros = _split_ros_args(argv)
    parser = register_play(argparse.ArgumentParser(prog="robossm bags play", description=__doc__.splitlines()[0]))
    args = parser.parse_args(ours)
    args.ros_args = ros
    return play(args)


def _msg_class(ros_type: str):
    pkg, _, name = ros_type.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def play(args: argparse.Namespace) -> int:
    """Publish the bag ``args.path`` (see :func:`register_play`); returns an exit code."""
    if args.rate <= 0:
        print(f"error: --rate must be > 0, got {args.rate}", file=sys.stderr)
        return 2
    try:
        topics = TopicMap.from_overrides(args.topic)
        loc, msgs = read_raw_messages(Path(args.path), topics, list(args.roles),
                                      hint="Map other names with --topic ROLE=TOPIC.")
    except (BagError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not msgs:
        print(f"error: {loc}: the bag has no messages on {list(args.roles)}", file=sys.stderr)
        return 1

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    contract = load_contract()
    ctx = rclpy.Context()
    default_local_discovery()  # DDS on loopback unless the user set a discovery range
    rclpy.init(args=["bag_player", *getattr(args, "ros_args", [])], context=ctx)
    node = None
    try:
        node = rclpy.create_node(args.node_name, context=ctx)
        qos = qos_profile_sensor_data if args.qos == "sensor" else QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {role: node.create_publisher(_msg_class(contract.topics[role].type), contract.topics[role].name, qos)
                for role in args.roles}
        log = node.get_logger()
        if args.wait_timeout > 0:
            deadline = time.monotonic() + args.wait_timeout
            while True:
                lacking = [p.topic_name for p in pubs.values() if p.get_subscription_count() == 0]
                if not lacking:
                    break
                if time.monotonic() > deadline:
                    print(f"error: no subscriber on {lacking} after {args.wait_timeout:.1f} s "
                          f"(pass --wait-timeout 0 to play anyway)", file=sys.stderr)
                    return 1
                time.sleep(0.02)
        if args.start_delay > 0:
            time.sleep(args.start_delay)
        log.info(f"playing {loc}: {len(msgs)} messages on {[p.topic_name for p in pubs.values()]}")
        t0_bag, t0 = msgs[0][0], time.perf_counter()
        for log_ns, role, raw in msgs:
            due = t0 + (log_ns - t0_bag) / 1e9 / args.rate
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            pubs[role].publish(raw)  # raw CDR bytes exactly as recorded
        took = time.perf_counter() - t0
        span = (msgs[-1][0] - t0_bag) / 1e9
        played = f"played {len(msgs)} messages of {loc} in {took:.2f} s (bag span {span:.2f} s, rate {args.rate})"
        unacked = _unacknowledged(node, pubs.values()) if args.qos == "reliable" else []
        if unacked:
            print(f"error: {played}, but not every subscriber acknowledged them within {ACK_TIMEOUT_S:g} s: "
                  f"{'; '.join(unacked)} (a stopped or stalled subscriber may have missed messages)", file=sys.stderr)
            return 1
        print(played)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _unacknowledged(node, pubs) -> list[str]:
    """"topic (subscribers /a, /b)" for each publisher whose messages some subscriber has not acknowledged
    within :data:`ACK_TIMEOUT_S` (one deadline for all of them, not one per topic)."""
    from rclpy.duration import Duration  # deferred: as in play(), rclpy loads once the bag has been read

    deadline = time.monotonic() + ACK_TIMEOUT_S
    out = []
    for p in pubs:
        left = max(0.0, deadline - time.monotonic())
        if not p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            subs = sorted({(i.node_namespace.rstrip("/") + "/" + i.node_name)
                           for i in node.get_subscriptions_info_by_topic(p.topic_name)})
            out.append(f"{p.topic_name} (subscribers {', '.join(subs) or 'none left'})")
    return out


if __name__ == "__main__":
    sys.exit(main())
