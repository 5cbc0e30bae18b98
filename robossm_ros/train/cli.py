"""`robossm train`: the single CLI layer over TrainConfig (same flags under torchrun)."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import MISSING, fields

from robossm_ros.models.registry import MODEL_NAMES
from robossm_ros.sim.suites import list_tasks
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.pretrain import EncoderPretrainer
from robossm_ros.train.trainer import Trainer

_HELP = {
    "stage": "policy (prompt + query sequences) or encoder (frame-level pre-training of the observation "
             "encoder on the bags' object poses; --batch-size then counts frames)",
    "bags": "demo bag directories (searched recursively)",
    "out": "run directory; an existing run there is resumed",
    "model": f"one of {', '.join(MODEL_NAMES)}",
    "size": "model size preset: cpu (default) or paper",
    "tasks": "training tasks (default: the suite's train split, or every task in the bags)",
    "keypoints": "spatial-softmax keypoints per camera added to the CNN's grid features (0 = the paper's encoder)",
    "grad_clip": "clip the global gradient norm to this before each step (0 = off)",
    "lr": "peak learning rate of the cosine schedule (paper: 1e-4)",
    "init_from": "checkpoint whose whole policy starts the run (e.g. an end-to-end phase after a frozen one)",
    "aux_objects": "weight of the training-only loss regressing every object's position from each frame "
                   "(bags with /object_poses); 0 = off",
}


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", default="", help="take the training tasks from this suite's train split")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    for f in fields(TrainConfig):
        name = "--" + f.name.replace("_", "-")
        default = f.default if f.default is not MISSING else f.default_factory()
        kind = type(default)
        if kind is bool:
            parser.add_argument(name, action=argparse.BooleanOptionalAction, default=default,
                                help=_HELP.get(f.name, ""))
        elif kind in (list, tuple):
            elem = float if f.name == "betas" else str
            parser.add_argument(name, nargs="+", type=elem, default=default, help=_HELP.get(f.name, ""))
        else:
            parser.add_argument(name, type=kind, default=default, help=_HELP.get(f.name, "") or None)
    parser.set_defaults(func=run)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    values = {f.name: getattr(args, f.name) for f in fields(TrainConfig)}
    if args.suite and not values["tasks"]:
        values["tasks"] = list_tasks(args.suite, "train")
    if not values["bags"]:
        raise SystemExit("robossm train: --bags is required (directories of demo bags)")
    return TrainConfig(**values)


def run(args: argparse.Namespace) -> int:
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"robossm train: {exc}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(cfg.__dict__, indent=1))
        return 0
    try:  # the data or a source checkpoint does not fit the config: one line, no traceback
        trainer = EncoderPretrainer(cfg) if cfg.stage == "encoder" else Trainer(cfg)
    except ValueError as exc:
        print(f"robossm train: {exc}", file=sys.stderr)
        return 2
    metrics = trainer.run()
    print(json.dumps(metrics))
    return 0
