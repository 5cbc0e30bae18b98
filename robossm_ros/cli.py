"""The ``robossm`` command line: one entry point, one subcommand group per capability.

Each group lives next to the code it drives and exposes ``register(parser)``; it is imported only
when needed so ``robossm --help`` stays fast and a missing optional dependency of one group does not
break the others. This is the entry layer: it may use the core and the ROS side alike, and it is where
the two meet, so that the core never imports the ROS side: ``robossm eval --over-ros`` is the core's
``eval`` parser with the ROS-side harness's way plugged in, ``robossm bags play`` the core's ``bags``
parser with the bag player (a node) plugged in.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> (module exposing register(subparsers), one-line help)
GROUPS = {
    "bench": ("robossm_ros.bench.cli", "benchmarks that print measured figures"),
    "demos": ("robossm_ros.sim.cli", "generate demonstrations with the scripted LIBERO experts"),
    "bags": ("robossm_ros.data.cli", "inspect and play demonstration bags"),
    "train": ("robossm_ros.train.cli", "train a RoboSSM / ICRT / MTL policy on demo bags"),
    "eval": ("robossm_ros.eval.cli", "evaluate a policy in LIBERO on unseen tasks"),
    "dagger": ("robossm_ros.eval.dagger", "roll a policy out in training scenes, the expert labelling every "
                                          "step (DAgger bags: training queries)"),
}
# groups that take ways of their own from the ROS side: group -> modules exposing WAY (eval's Way)
ROS_WAYS = {"eval": ("robossm_ros.ros.eval_over_ros",)}
PLAYER = "robossm_ros.nodes.bag_player"


def add_bags_play(sub) -> argparse.ArgumentParser:
    """``robossm bags play``: the subcommand the ``bags`` group takes from the ROS side."""
    # Everything after `play` (options included, even --help) goes to the player untouched: a
    # prefix character no argument uses keeps argparse from reading any of it as an option here.
    p = sub.add_parser("play", help="publish a bag onto its ROS 2 topics with its original timing",
                       add_help=False, prefix_chars="\x01")
    p.add_argument("player_args", nargs="*", help=f"arguments of {PLAYER}.main(argv)")
    p.set_defaults(func=bags_play)
    return p


def bags_play(args) -> int:
    """Run the bag player with the arguments after ``play``."""
    try:  # imported when run, like the groups: the player needs ROS 2 (rclpy), `bags inspect` does not
        player = importlib.import_module(PLAYER)
    except ImportError as exc:  # rclpy / its RMW missing
        print(f"error: `robossm bags play` needs {PLAYER} and ROS 2 (rclpy), which could not be imported: "
              f"{exc}", file=sys.stderr)
        return 1
    return int(player.main(list(args.player_args)) or 0)


# groups that take subcommands from the ROS side: group -> functions adding each to its subparsers
ROS_COMMANDS = {"bags": (add_bags_play,)}


def _registrar(name: str):
    """Import group ``name`` (and its ROS-side ways or subcommands); return what adds its options to a parser."""
    mod = importlib.import_module(GROUPS[name][0])
    if name in ROS_WAYS:
        ways = [importlib.import_module(m).WAY for m in ROS_WAYS[name]]
        return lambda parser: mod.register(parser, ways)
    if name in ROS_COMMANDS:
        return lambda parser: mod.register(parser, ROS_COMMANDS[name])
    return mod.register


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robossm", description="robossm_ros: in-context imitation learning with Longhorn policies.")
    sub = parser.add_subparsers(dest="group", metavar="{" + ",".join(GROUPS) + "}")
    wanted = argv[0] if argv and argv[0] in GROUPS else None
    for name, (module, help_) in GROUPS.items():
        if wanted is not None and name != wanted:
            sub.add_parser(name, help=help_)
            continue
        try:
            register = _registrar(name)
        except ModuleNotFoundError as exc:
            if wanted == name and not exc.name.startswith("robossm_ros"):
                raise
            sub.add_parser(name, help=f"{help_} (unavailable: {exc})")
            continue
        register(sub.add_parser(name, help=help_))
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    except ValueError as exc:
        # a bad bag or checkpoint given on the command line, wherever a group lets it escape (e.g. the
        # training cache): one line naming the file, not a traceback
        from robossm_ros.data.bag_format import BagError  # deferred: needed only on an error; imports rosbags
        from robossm_ros.models.checkpoint import CheckpointError  # deferred: needed only on an error; imports torch

        if not isinstance(exc, (BagError, CheckpointError)):
            raise
        group = argv[0] if argv and argv[0] in GROUPS else ""
        print(f"robossm {group}: {exc}".replace("  ", " "), file=sys.stderr)
        return 1


def _main(argv: list[str]) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    return int(func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
