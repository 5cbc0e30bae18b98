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
from dataclasses import dataclass
from pathlib import Path

from robossm_ros.config import add_options, build, option
from robossm_ros.sim import suites
from robossm_ros.sim.demos import (GenerateConfig, RatesConfig, expert_rates, format_generate_table,
                                   format_rates_table, generate)
from robossm_ros.sim.render_detail import render_record


@dataclass
class DemosOutput:
    """How ``robossm demos generate`` and ``rates`` report besides their table."""

    progress: bool = option(True, help="a progress bar")
    json: Path | None = option(None, help="also write the per-task table as JSON")


def register(parser: argparse.ArgumentParser) -> None:
    """Add the ``demos`` subcommands to the group's parser (see robossm_ros/cli.py)."""
    sub = parser.add_subparsers(dest="demos_cmd", metavar="{generate,rates,suites}")

    g = sub.add_parser("generate",
                       help="run the experts, keep the successes, write one bag per demo")
    add_options(g, GenerateConfig, DemosOutput)
    g.set_defaults(func=_generate)

    r = sub.add_parser("rates", help="expert success rate per task (no cameras, nothing written)")
    add_options(r, RatesConfig, DemosOutput)
    r.set_defaults(func=_rates)

    s = sub.add_parser("suites", help="list the suites, their tasks and split")
    s.add_argument("--suite", default=None, help="only this suite")
    s.set_defaults(func=_suites)


def _generate(args) -> int:
    output = build(DemosOutput, args)
    try:
        cfg = build(GenerateConfig, args)
    except (KeyError, ValueError) as exc:
        print(f"robossm demos generate: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    stats = generate(cfg, progress=output.progress)
    wall = time.perf_counter() - t0
    print(format_generate_table(stats))
    written = sum(s.written for s in stats)
    print(f"wrote {written} demos in {wall:.1f} s ({60 * written / wall if wall else 0:.2f} "
          f"demos/min, {cfg.workers} worker(s), {cfg.image_size} px, render detail {cfg.render_detail}) "
          f"under {cfg.out / cfg.suite}")
    for s in stats:
        for note in s.notes:
            print(f"note: {note}")
    if output.json:
        _write_json(output.json, {"suite": cfg.suite, "wall_s": wall, "workers": cfg.workers,
                                "image_size": cfg.image_size, "seed": cfg.seed,
                                **render_record(cfg.render_detail), "action_noise": cfg.action_noise,
                                "noise_schedule": cfg.noise_schedule, "hold_jitter": cfg.hold_jitter,
                                "tasks": [_row(s) for s in stats]})
    short = [s.task for s in stats if s.existing + s.written < cfg.per_task]
    if short:
        print(f"fewer than {cfg.per_task} demos for: {short}", file=sys.stderr)
        return 1
    return 0


def _rates(args) -> int:
    output = build(DemosOutput, args)
    try:
        cfg = build(RatesConfig, args)
    except (KeyError, ValueError) as exc:
        print(f"robossm demos rates: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    stats = expert_rates(cfg, progress=output.progress)
    print(format_rates_table(cfg.suite, stats))
    print(f"({time.perf_counter() - t0:.0f} s, init states 0..{cfg.init_states - 1}, "
          f"seed {cfg.seed}, {cfg.workers} worker(s))")
    if output.json:
        _write_json(output.json, {"suite": cfg.suite, "init_states": cfg.init_states,
                                  "seed": cfg.seed, "tasks": [_row(s) for s in stats]})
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
