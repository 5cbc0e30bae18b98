"""`robossm eval`: rollouts of a policy on a suite's unseen (test) tasks, in process or over ROS.

    robossm eval --checkpoint [LABEL=]PATH ... --bags DIR [--preset NAME | --suite S ...] --out DIR
    robossm eval --over-ros --checkpoint PATH --prompt-bags PATH ...   (sim_bridge_node + policy_node)
    robossm eval --report DIR [--preset NAME]                          (table + plot from episodes.jsonl)
    robossm eval --grasp-report DIR                                    (where the gripper first closed, per curve)
    robossm eval --preset libero_object_prompt_swap --checkpoint ... --bags TRAINING_BAGS   (right vs wrong prompt)
    robossm eval --offline --checkpoint [LABEL=]PATH ... --bags DIR    (prompted action error, no simulator)

One parser, built once: each way of evaluating (a :class:`Way`: in process, ``--offline``, and the ways
the entry point plugs in, ``--over-ros``) adds the options only it takes; the options several take
are declared once here, each way filling in its own defaults. An option of another way is refused.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from robossm_ros.eval import grasp, offline, presets, report
from robossm_ros.eval import swap as S
from robossm_ros.eval.protocol import Point, ResultsFile
from robossm_ros.eval.runner import bags_by_task, evaluate
from robossm_ros.models.checkpoint import load_policy, read_checkpoint_info
from robossm_ros.sim import suites
from robossm_ros.sim.render_detail import RENDER_DETAIL, RENDER_DETAILS


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


@dataclass(frozen=True)
class Way:
    """One way of evaluating that ``robossm eval`` offers.

    Args:
        flag: the option that picks it (``--offline``); "" for the default one (in-process rollouts).
        title: what it does: the flag's help, and the heading of its options in ``--help``.
        add_arguments: adds the options only this way takes to an argument group; returns them.
        uses: the shared options (see :func:`add_shared_arguments`, by dest) it reads as well.
        run: runs it on a Namespace holding exactly its own options and the shared ones it uses;
            returns the exit code.
        defaults: its values of the shared options it uses, where the user gives none.
    """

    flag: str
    title: str
    add_arguments: Callable[[Any], list[argparse.Action]]
    uses: frozenset[str]
    run: Callable[[argparse.Namespace], int]
    defaults: dict[str, Any] = field(default_factory=dict)


def add_shared_arguments(p) -> list[argparse.Action]:
    """The options that several ways take; which ones, and their defaults, are each way's."""
    return [
        p.add_argument("--checkpoint", action="append", default=[], metavar="[LABEL=]PATH",
                       help="checkpoint to evaluate (repeat for several curves; LABEL defaults to the model "
                       "type); --over-ros: one PATH"),
        p.add_argument("--bags", help="directory of the test tasks' demonstration bags (the prompt pool)"),
        p.add_argument("--suite", help="suite whose test split is evaluated (default: the preset's, or "
                       "libero_object)"),
        p.add_argument("--tasks", nargs="+", help="tasks to evaluate (default: the suite's test split)"),
        p.add_argument("--prompt-demos", type=_ints, metavar="N[,N...]",
                       help="N_test values, e.g. 1,2,4 (default: the preset's or 2; --offline: "
                       "1,2,4,8,16,31); --over-ros: one N, the first N bags found (default 0: all)"),
        p.add_argument("--gamma", type=_floats, help="beta-scaling gammas, e.g. 0.6,1.0; --over-ros: one (default 1)"),
        p.add_argument("--episodes", type=int, default=None, metavar="K",
                       help="episodes per task per point (default the preset's or 20, the paper's); --over-ros: "
                       "episodes from K consecutive init states (default 1)"),
        p.add_argument("--max-steps", type=int, default=None, help="episode limit (default: the suite's)"),
        p.add_argument("--render-detail", choices=RENDER_DETAILS, default=RENDER_DETAIL,
                       help="what the simulator's cameras draw: full or fast (visual meshes reduced, same "
                       "physics; README Rendering); recorded with every episode"),
        p.add_argument("--device", default="cpu", help="torch device (of the policy node with --over-ros)"),
        p.add_argument("--seed", type=int, default=None,
                       help="--offline: the query and prompt draw; --over-ros: the simulator reset seed (default 0)"),
        p.add_argument("--threads", type=int, default=None,
                       help="torch threads (per simulator process; default: cores / workers; --offline: 1)"),
        p.add_argument("--out", help="results directory (default: results/<preset>; re-running resumes); "
                       "--over-ros: also write the results JSON to this file"),
        p.add_argument("--report", metavar="DIR",
                       help="only summarise DIR/episodes.jsonl (--offline: DIR/queries.csv)"),
    ]


def register(parser: argparse.ArgumentParser, extra_ways: Sequence[Way] = ()) -> None:
    """Build ``robossm eval``'s parser: the shared options, then each way's.

    Args:
        parser: the ``eval`` subparser.
        extra_ways: ways this package's core does not hold (``--over-ros``, from the ROS-side harness),
            plugged in by the entry point.
    """
    ways = (IN_PROCESS, OFFLINE, *extra_ways)
    parser.description = __doc__.splitlines()[0]
    pick = parser.add_mutually_exclusive_group()
    picked_by = {w.flag: pick.add_argument(w.flag, action="store_true", help=w.title) for w in ways if w.flag}
    shared = add_shared_arguments(parser.add_argument_group("options of several ways (each option says whose)"))
    own = {w.flag: w.add_arguments(parser.add_argument_group(f"{w.flag}: {w.title}" if w.flag else w.title))
           for w in ways}
    parser.set_defaults(func=functools.partial(_run, ways, picked_by, shared, own))


def _run(ways, picked_by, shared, own, args: argparse.Namespace) -> int:
    """Run the way the arguments pick, on its own options; refuse the options of the others."""
    way = next((w for w in ways if w.flag and getattr(args, picked_by[w.flag].dest)), ways[0])
    values, foreign = {}, []
    for a in shared:
        given = getattr(args, a.dest) != a.default
        if a.dest in way.uses:
            values[a.dest] = getattr(args, a.dest) if given else way.defaults.get(a.dest, a.default)
        elif given:
            foreign.append(a.option_strings[0])
    for w in ways:
        for a in own[w.flag]:
            if w is way:
                values[a.dest] = getattr(args, a.dest)
            elif getattr(args, a.dest) != a.default:
                foreign.append(a.option_strings[0])
    if foreign:
        print(f"robossm eval: {', '.join(foreign)}: not an option of {way.flag or 'the in-process evaluation'}",
              file=sys.stderr)
        return 2
    return int(way.run(argparse.Namespace(**values)) or 0)


def _checkpoints(specs: list[str]) -> list[tuple[str, str]]:
    out = []
    for spec in specs:
        label, _, path = spec.rpartition("=")
        label = label or read_checkpoint_info(path)["name"]
        out.append((label, path))
    return out


# ------------------------------------------------------------------------------------ in process
def _add_in_process_arguments(p) -> list[argparse.Action]:
    return [
        p.add_argument("--preset", help="a named experiment (see robossm_ros/eval/presets.py)"),
        p.add_argument("--dilation", type=_ints, help="time dilation alphas, e.g. 1,2,4"),
        p.add_argument("--seeds", type=_ints, default=None,
                       help="evaluation seeds (prompt draw, init states); default the preset's or 0,1,2"),
        p.add_argument("--workers", type=int, default=1, help="simulator processes"),
        p.add_argument("--grasp-report", metavar="DIR",
                       help="only tally DIR/episodes.jsonl by where the gripper first closed (DIR/grasp.csv)"),
        p.add_argument("--init-states", metavar="RANGE",
                       help="prompt swap: the init states episodes start from, e.g. 40-49 (less any a training "
                       "demo of the scene used; default: those above the highest used)"),
        p.add_argument("--tasks-per-scene", type=int, default=None, metavar="K",
                       help="prompt swap: the first K tasks of each scene (0: all; default the preset's)"),
        p.add_argument("--videos", type=int, default=0, metavar="K",
                       help="write an agentview GIF of the first K episodes of each point (OUT/videos/)"),
        p.add_argument("--tsne", type=int, default=0, metavar="K",
                       help="latent t-SNE plot, prompt vs rollout, of the first K episodes of each point "
                       "(OUT/tsne/; Fig. 9)"),
    ]


def run_in_process(args: argparse.Namespace) -> int:
    """Rollouts in LIBERO in this process (or its simulator workers); or only their reports."""
    try:
        preset = presets.get_preset(args.preset) if args.preset else None
    except KeyError as exc:
        print(f"robossm eval: {exc.args[0]}", file=sys.stderr)
        return 2
    x = preset.x if preset else ("prompt_demos" if not (args.gamma or args.dilation) else
                                 ("gamma" if args.gamma else "dilation"))
    title = preset.title if preset else "evaluation"
    if args.grasp_report:
        out = Path(args.grasp_report)
        return _write_grasp_report(ResultsFile(out / "episodes.jsonl").rows, out, required=True)
    out = Path(args.out or args.report or f"results/{args.preset or 'eval'}")
    if args.report:
        rows = ResultsFile(out / "episodes.jsonl").rows
        return _write_report(rows, x, title, out)
    if not args.checkpoint or not args.bags:
        print("robossm eval: --checkpoint and --bags are required", file=sys.stderr)
        return 2
    try:
        # every input is read inside this block (checkpoints' config.json first of all): a missing,
        # invalid or future-format checkpoint, an unknown suite or too few bags is one line, not a traceback
        res = _evaluate(args, preset, out)
    except (ValueError, FileNotFoundError, KeyError) as exc:  # CheckpointError and BagError are ValueErrors
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"robossm eval: {msg}", file=sys.stderr)
        return 1
    return _write_report(res.rows, x, title, out)


def _evaluate(args, preset, out: Path):
    """The evaluation points of ``args`` (checkpoints x tasks x N x alpha x gamma x seed), evaluated."""
    suite = args.suite or (preset.suite if preset else "libero_object")
    swap = bool(preset and preset.prompt_swap)
    tasks = args.tasks or suites.list_tasks(suite, preset.split if preset else "test")
    ns = args.prompt_demos or (list(preset.prompt_demos) if preset else [2])
    alphas = args.dilation or (list(preset.dilation) if preset else [1])
    gammas = args.gamma or (list(preset.gamma) if preset else [1.0])
    args.seeds = args.seeds or (list(preset.seeds) if preset and preset.seeds else [0, 1, 2])
    if args.episodes is None:
        args.episodes = preset.episodes if preset and preset.episodes else 20
    if swap:
        return _evaluate_swap(args, preset, out, suite, tasks, ns, alphas, gammas)
    if args.init_states or args.tasks_per_scene is not None:
        raise ValueError("--init-states and --tasks-per-scene belong to the prompt swap "
                         "(--preset libero_object_prompt_swap)")
    points = []
    for label, ckpt in _checkpoints(args.checkpoint):
        info = read_checkpoint_info(ckpt)
        # the weights too, once, here: a truncated, pickled or NaN checkpoint fails now with its name,
        # not in a worker after the simulator is built
        load_policy(ckpt)
        if not info["config"]["use_prompts"]:
            n_grid = [0]  # MTL: no prompt
        elif preset and preset.match_train:
            n_grid = [int(info["extra"].get("train_prompt_demos", ns[0]))]
        else:
            n_grid = ns
        for task in tasks:
            for n in n_grid:
                for a in alphas:
                    for g in gammas:
                        for seed in args.seeds:
                            points.append(Point(label, ckpt, suite, task, n, a, g, seed))
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(vars(args) | {"suite": suite, "tasks": tasks}, indent=1, default=str))
    partial = preset.partial_credit if preset else suites.get_suite(suite).partial_credit
    return evaluate(points, args.bags, out / "episodes.jsonl", episodes=args.episodes, workers=args.workers,
                    threads=args.threads, device=args.device, max_steps=args.max_steps, partial_credit=partial,
                    videos=args.videos, tsne=args.tsne or (preset.tsne if preset else 0),
                    render_detail=args.render_detail)


def _evaluate_swap(args, preset, out: Path, suite: str, tasks: list[str], ns, alphas, gammas):
    """The prompt swap (robossm_ros/eval/swap.py): each task with its own and a same-scene task's prompt."""
    k = preset.tasks_per_scene if args.tasks_per_scene is None else args.tasks_per_scene
    scene_tasks = suites.list_tasks(suite, "train")
    if not args.tasks or args.tasks_per_scene is not None:  # --tasks alone: exactly those
        tasks = S.per_scene(tasks, k)
    pairs = S.swap_pairs(tasks, scene_tasks)
    init_range = S.parse_ranges(args.init_states) if args.init_states else None
    ckpts = _checkpoints(args.checkpoint)
    for _, ckpt in ckpts:
        load_policy(ckpt)  # every checkpoint's weights up front: a bad one fails here, naming it
    points = S.swap_points(ckpts, suite, pairs, ns, alphas, gammas, args.seeds)
    index = bags_by_task(args.bags)
    plan = S.plan_swap(points, index, args.episodes, init_range)
    inits = {}
    for point, _, init, _ in plan:
        inits.setdefault(point.task, []).append(init)
    res_path = out / "episodes.jsonl"
    out.mkdir(parents=True, exist_ok=True)
    _warn_used_inits(res_path, index)
    (out / "config.json").write_text(json.dumps(
        vars(args) | {"suite": suite, "tasks": tasks, "pairs": pairs, "prompt_demos": ns,
                      "episode_init_states": {t: sorted(set(v)) for t, v in inits.items()}}, indent=1, default=str))
    partial = preset.partial_credit or suites.get_suite(suite).partial_credit
    return evaluate(points, args.bags, res_path, episodes=args.episodes, workers=args.workers,
                    threads=args.threads, device=args.device, max_steps=args.max_steps, partial_credit=partial,
                    videos=args.videos, tsne=args.tsne or preset.tsne, plan=plan, render_detail=args.render_detail)


def _warn_used_inits(path: Path, index: dict) -> None:
    """A resumed prompt swap whose earlier episodes started from init states demos generated since use."""
    if not path.is_file():
        return
    used: dict[str, set[int]] = {}
    bad = set()
    for r in ResultsFile(path).rows:
        scene = S.scene_of(r["task"])
        if scene not in used:
            used[scene] = S.scene_used_inits(index, scene)
        if r.get("init_state") in used[scene]:
            bad.add((r["task"], r["init_state"]))
    if bad:
        print(f"robossm eval: warning: {len(bad)} (task, init state) pairs in {path} are now used by training "
              f"demonstrations of their scene (demos generated since?): {sorted(bad)[:5]}", file=sys.stderr)


def _write_grasp_report(rows: list[dict], out: Path, required: bool = False) -> int:
    """OUT/grasp.csv: per curve and prompt size, the failed and all episodes by where the gripper first
    closed (robossm_ros/eval/grasp.py)."""
    if not any("grasp" in r for r in rows):
        if required:
            print(f"robossm eval: no episode in {out}/episodes.jsonl has a grasp record", file=sys.stderr)
            return 1
        return 0
    table = grasp.write_tally(rows, out / "grasp.csv")
    print(grasp.format_tally(table))
    print(f"wrote {out}/grasp.csv")
    return 0


def _write_report(rows: list[dict], x: str, title: str, out: Path) -> int:
    if not rows:
        print(f"robossm eval: no episodes in {out}/episodes.jsonl", file=sys.stderr)
        return 1
    summary = report.summarize(rows, x)
    print(report.format_table(summary, x))
    report.write_csv(summary, out / "summary.csv")
    report.plot(summary, x, title, out / "plot.png")
    print(f"wrote {out}/summary.csv, {out}/plot.png ({len(rows)} episodes in {out}/episodes.jsonl)")
    _write_grasp_report(rows, out)
    return 0


# ------------------------------------------------------------------------------------ offline
def _add_offline_arguments(p) -> list[argparse.Action]:
    return [
        p.add_argument("--queries", type=int, default=4, help="held-out query demonstrations per task"),
        p.add_argument("--other-prompt", choices=("task", "scene"), default="task",
                       help="the control prompt: another (unseen) task's (default), or another task's OF THE "
                       "SAME SCENE (training scenes of e.g. libero_object_ambiguous; tasks default to the "
                       "suite's training tasks with bags)"),
        p.add_argument("--query-init-states", metavar="RANGE",
                       help="draw the queries among the bags from these init states, e.g. 12-19 (demos the "
                       "checkpoint was not trained on)"),
    ]


def run_offline(args: argparse.Namespace) -> int:
    """The prompted action error on recorded demos (:mod:`robossm_ros.eval.offline`); or its report."""
    title = offline.title(args.suite, args.other_prompt)
    if args.report:
        if not (Path(args.report) / "queries.csv").is_file():
            print(f"robossm eval --offline: no {Path(args.report) / 'queries.csv'}", file=sys.stderr)
            return 1
        cfg = Path(args.report) / "config.json"
        if cfg.is_file():  # the title of the run it summarises
            saved = json.loads(cfg.read_text())
            title = offline.title(saved.get("suite", args.suite), saved.get("other_prompt", "task"))
        offline.report(Path(args.report), title)
        return 0
    if not args.checkpoint or not args.bags:
        print("robossm eval --offline: --checkpoint and --bags are required", file=sys.stderr)
        return 1
    torch.set_num_threads(max(1, args.threads))
    scene = args.other_prompt == "scene"
    out = Path(args.out or ("results/libero_object_offline_same_scene" if scene else "results/libero_object_offline"))
    try:
        tasks = args.tasks or suites.list_tasks(args.suite, "train" if scene else "test")
        query_inits = S.parse_ranges(args.query_init_states) if args.query_init_states else None
        rows = offline.offline_sweep(_checkpoints(args.checkpoint), args.bags, tasks, args.prompt_demos,
                                     args.queries, args.seed, other_prompt=args.other_prompt,
                                     query_inits=query_inits, skip_missing=scene and not args.tasks)
        tasks = list(dict.fromkeys(r["task"] for r in rows)) or tasks
    except (ValueError, FileNotFoundError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"robossm eval --offline: {msg}", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(vars(args) | {"tasks": tasks}, indent=1) + "\n")
    offline.write_csv(rows, out / "queries.csv")
    offline.report(out, title)
    return 0


IN_PROCESS = Way(
    "", "rollouts in LIBERO, in process (the default)", _add_in_process_arguments,
    frozenset({"checkpoint", "bags", "suite", "tasks", "prompt_demos", "gamma", "episodes", "max_steps", "device",
               "threads", "out", "report", "render_detail"}),
    run_in_process)
OFFLINE = Way(
    "--offline", "prompted action error on recorded demos, no simulator", _add_offline_arguments,
    frozenset({"checkpoint", "bags", "suite", "tasks", "prompt_demos", "seed", "threads", "out", "report"}),
    run_offline,
    defaults={"suite": "libero_object", "prompt_demos": [1, 2, 4, 8, 16, 31], "seed": 0, "threads": 1})
