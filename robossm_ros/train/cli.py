"""`robossm train`: TrainConfig's fields as options (robossm_ros/config.py; same flags under torchrun)."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass

from robossm_ros.config import add_options, build, option
from robossm_ros.sim.suites import list_tasks
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.pretrain import EncoderPretrainer
from robossm_ros.train.trainer import Trainer


@dataclass
class TrainCommand:
    """What ``robossm train`` does besides the run's own config."""

    suite: str = option("", help="take the training tasks from this suite's train split")
    print_config: bool = option(False, help="print the resolved config and exit")


def register(parser: argparse.ArgumentParser) -> None:
    add_options(parser, TrainCommand, TrainConfig)
    parser.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """Raises: ValueError naming the option of a value TrainConfig does not take."""
    command = build(TrainCommand, args)
    if not getattr(args, "bags", None):
        raise SystemExit("robossm train: --bags is required (directories of demo bags)")
    if command.suite and not getattr(args, "tasks", None):
        args = argparse.Namespace(**(vars(args) | {"tasks": list_tasks(command.suite, "train")}))
    return build(TrainConfig, args)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"robossm train: {exc}", file=sys.stderr)
        return 2
    if build(TrainCommand, args).print_config:
        print(json.dumps(asdict(cfg), indent=1))
        return 0
    try:  # the data or a source checkpoint does not fit the config: one line, no traceback
        trainer = EncoderPretrainer(cfg) if cfg.stage == "encoder" else Trainer(cfg)
    except ValueError as exc:
        print(f"robossm train: {exc}", file=sys.stderr)
        return 2
    metrics = trainer.run()
    print(json.dumps(metrics))
    return 0
