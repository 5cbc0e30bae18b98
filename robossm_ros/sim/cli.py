"""``robossm demos ...``: generate demonstration bags with the scripted experts, measure them.

    robossm demos generate --suite libero_object --per-task 10 --out data/demos [--workers 2]
    robossm demos rates --suite libero_object --init-states 20
    robossm demos suites
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from robossm_ros.data.episode import IMAGE_SIZE
from robossm_ros.resources import data_root
from robossm_ros.sim import suites
from robossm_ros.sim.action_noise import NOISE_SCHEDULES
from robossm_ros.sim.render_detail import RENDER_DETAIL, RENDER_DETAILS
from robossm_ros.sim.demos import GenerateConfig, expert_rates, format_generate_table, format_rates_table, generate


def register(parser: argparse.ArgumentParser) -> None:
    """Add the ``demos`` subcommands to the group's parser (see robossm_ros/cli.py)."""
    sub = parser.add_subparsers(dest="demos_cmd", metavar="{generate,rates,suites}")

    g = sub.add_parser("generate",
                       help="run the experts, keep the successes, write one bag per demo")
    g.add_argument("--suite", required=True, help="project suite (see `robossm demos suites`)")
    g.add_argument("--tasks", nargs="+", default=None, help="subset of the suite's task names")
    g.add_argument("--split", choices=("train", "test", "all"), default="all")
    g.add_argument("--per-task", type=int, default=10, help="demos per task (existing bags count)")
    g.add_argument("--out", type=Path, default=data_root() / "demos",
                   help="dataset root; bags go to OUT/<suite>/<task>/demo_<init:03d> "
                        "(default $ROBOSSM_DATA/demos)")
    g.add_argument("--workers", type=int, default=1, help="simulator processes (one env each)")
    g.add_argument("--image-size", type=int, default=IMAGE_SIZE, help="camera resolution in pixels")
    g.add_argument("--seed", type=int, default=0, help="expert randomness seed")
    g.add_argument("--scenes", choices=("libero", "sampled"), default="libero",
                   help="libero: LIBERO's 50 fixed init states (the evaluation scenes); sampled: "
                        "fresh scenes from the task's placement sampler (indices 1000+), e.g. "
                        "prompt demos of a test task that leave every evaluation scene unused")
    g.add_argument("--render-detail", choices=RENDER_DETAILS, default=RENDER_DETAIL,
                   help="what the cameras draw: full (every mesh as shipped) or fast (visual meshes "
                        "reduced, same physics; see README Rendering); recorded in each bag")
    g.add_argument("--action-noise", type=float, default=0.0, metavar="SIGMA",
                   help="DART: add Gaussian noise of this std (action units, 1 = 5 cm / 0.5 rad per step; "
                        "0..1) to the arm part of every executed action; the bag records the expert's clean "
                        "action (default 0: none)")
    g.add_argument("--noise-schedule", choices=NOISE_SCHEDULES, default="constant",
                   help="constant: every demo uses SIGMA; uniform: each demo draws its own from U(0, SIGMA)")
    g.add_argument("--hold-jitter", type=int, default=0, metavar="STEPS",
                   help="add up to STEPS random steps to each pause of the expert's script, so grasps "
                        "close at more varied steps (default 0)")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--json", type=Path, default=None, help="also write the per-task table as JSON")
    g.set_defaults(func=_generate)

    r = sub.add_parser("rates", help="expert success rate per task (no cameras, nothing written)")
    r.add_argument("--suite", required=True)
    r.add_argument("--tasks", nargs="+", default=None)
    r.add_argument("--split", choices=("train", "test", "all"), default="all")
    r.add_argument("--init-states", type=int, default=20, help="init states 0..N-1 per task")
    r.add_argument("--workers", type=int, default=1)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--json", type=Path, default=None, help="also write the table as JSON")
    r.set_defaults(func=_rates)

    s = sub.add_parser("suites", help="list the suites, their tasks and split")
    s.add_argument("--suite", default=None, help="only this suite")
    s.set_defaults(func=_suites)


def _generate(args) -> int:
    try:
        cfg = GenerateConfig(suite=args.suite, out=args.out, per_task=args.per_task,
                             tasks=args.tasks, split=args.split, workers=args.workers,
                             image_size=args.image_size, seed=args.seed,
                             scenes=args.scenes, render_detail=args.render_detail,
                             action_noise=args.action_noise, noise_schedule=args.noise_schedule,
                             hold_jitter=args.hold_jitter)
    except (KeyError, ValueError) as exc:
        print(f"robossm demos generate: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    stats = generate(cfg, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    print(format_generate_table(stats))
    written = sum(s.written for s in stats)
    print(f"wrote {written} demos in {wall:.1f} s ({60 * written / wall if wall else 0:.2f} "
          f"demos/min, {cfg.workers} worker(s), {cfg.image_size} px, render detail {cfg.render_detail}) "
          f"under {cfg.out / cfg.suite}")
    for s in stats:
        for note in s.notes:
            print(f"note: {note}")
    if args.json:
        _write_json(args.json, {"suite": cfg.suite, "wall_s": wall, "workers": cfg.workers,
                                "image_size": cfg.image_size, "seed": cfg.seed,
                                "render_detail": cfg.render_detail, "action_noise": cfg.action_noise,
                                "noise_schedule": cfg.noise_schedule, "hold_jitter": cfg.hold_jitter,
                                "tasks": [_row(s) for s in stats]})
    short = [s.task for s in stats if s.existing + s.written < cfg.per_task]
    if short:
        print(f"fewer than {cfg.per_task} demos for: {short}", file=sys.stderr)
        return 1
    return 0


def _rates(args) -> int:
    try:
        tasks = args.tasks or suites.list_tasks(args.suite, args.split)
        unknown = [t for t in tasks if t not in suites.list_tasks(args.suite)]
        if unknown:
            raise ValueError(f"tasks not in suite {args.suite!r}: {unknown}")
    except (KeyError, ValueError) as exc:
        print(f"robossm demos rates: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    stats = expert_rates(args.suite, tasks, args.init_states, args.workers, args.seed,
                         progress=not args.no_progress)
    print(format_rates_table(args.suite, stats))
    print(f"({time.perf_counter() - t0:.0f} s, init states 0..{args.init_states - 1}, "
          f"seed {args.seed}, {args.workers} worker(s))")
    if args.json:
        _write_json(args.json, {"suite": args.suite, "init_states": args.init_states,
                                "seed": args.seed, "tasks": [_row(s) for s in stats]})
    return 0


def _suites(args) -> int:
    names = [args.suite] if args.suite else suites.suite_names()
    for name in names:
        try:
            s = suites.get_suite(name)
        except KeyError as exc:
            print(f"robossm demos suites: {exc}", file=sys.stderr)
            return 2
        extra = " partial credit" if s.partial_credit else ""
        trained = f", trains on {s.train_suite}" if s.train_suite else ""
        print(f"{name}: LIBERO {s.benchmark}, max {s.max_steps} steps{extra}{trained}")
        for t in s.train:
            print(f"  train  {t}")
        for t in s.test:
            print(f"  test   {t.task}\n           why: {t.why}")
    return 0


def _row(s) -> dict:
    return {"task": s.task, "existing": s.existing, "attempts": s.attempts,
            "successes": s.successes, "written": s.written,
            "mean_length": None if not s.lengths else round(s.mean_length, 1),
            "lengths": s.lengths, "failed_inits": s.failed_inits, "seconds": round(s.seconds, 1)}


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
