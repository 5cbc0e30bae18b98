"""`robossm eval`: rollouts of a policy on a suite's unseen (test) tasks, in process or over ROS.

    robossm eval --checkpoint [LABEL=]PATH ... --bags DIR [--preset NAME | --suite S ...] --out DIR
    robossm eval --over-ros --checkpoint PATH --prompt-bags PATH ...   (sim_bridge_node + policy_node)
    robossm eval --report DIR [--preset NAME]                          (table + plot from episodes.jsonl)
    robossm eval --grasp-report DIR                                    (where the gripper first closed, per curve)
    robossm eval --preset libero_object_prompt_swap --checkpoint ... --bags TRAINING_BAGS   (right vs wrong prompt)
    robossm eval --offline --checkpoint [LABEL=]PATH ... --bags DIR    (prompted action error, no simulator)
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

RAW_ARGS = True  # this group parses its own argv: `--over-ros` switches to another option set


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robossm eval", description=__doc__.splitlines()[0],
                                epilog="`robossm eval --over-ros --help` lists the options of the ROS path; "
                                "`robossm eval --offline --help` those of the prompted action error on "
                                "recorded demos (no simulator)")
    p.add_argument("--over-ros", action="store_true", help="run sim_bridge_node + policy_node over DDS instead")
    p.add_argument("--checkpoint", action="append", default=[], metavar="[LABEL=]PATH",
                   help="checkpoint to evaluate (repeat for several curves; LABEL defaults to the model type)")
    p.add_argument("--bags", help="directory of the test tasks' demonstration bags (the prompt pool)")
    p.add_argument("--preset", help="a named experiment (see robossm_ros/eval/presets.py)")
    p.add_argument("--suite", help="suite whose test split is evaluated (default: the preset's)")
    p.add_argument("--tasks", nargs="+", help="tasks to evaluate (default: the suite's test split)")
    p.add_argument("--prompt-demos", type=_ints, help="N_test values, e.g. 1,2,4 (default: the preset's or 2)")
    p.add_argument("--dilation", type=_ints, help="time dilation alphas, e.g. 1,2,4")
    p.add_argument("--gamma", type=_floats, help="beta-scaling gammas, e.g. 0.6,1.0")
    p.add_argument("--seeds", type=_ints, default=None,
                   help="evaluation seeds (prompt draw, init states); default the preset's or 0,1,2")
    p.add_argument("--episodes", type=int, default=None,
                   help="episodes per task per point (default the preset's or 20, the paper's)")
    p.add_argument("--workers", type=int, default=1, help="simulator processes")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per simulator process (default: cores / workers)")
    p.add_argument("--max-steps", type=int, default=None, help="episode limit (default: the suite's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", help="results directory (default: results/<preset>); re-running resumes")
    p.add_argument("--report", metavar="DIR", help="only summarise DIR/episodes.jsonl")
    p.add_argument("--grasp-report", metavar="DIR",
                   help="only tally DIR/episodes.jsonl by where the gripper first closed (DIR/grasp.csv)")
    p.add_argument("--init-states", metavar="RANGE",
                   help="prompt swap: the init states episodes start from, e.g. 40-49 (less any a training "
                   "demo of the scene used; default: those above the highest used)")
    p.add_argument("--tasks-per-scene", type=int, default=None, metavar="K",
                   help="prompt swap: the first K tasks of each scene (0: all; default the preset's)")
    p.add_argument("--videos", type=int, default=0, metavar="K",
                   help="write an agentview GIF of the first K episodes of each point (OUT/videos/)")
    p.add_argument("--tsne", type=int, default=0, metavar="K",
                   help="latent t-SNE plot, prompt vs rollout, of the first K episodes of each point (OUT/tsne/; Fig. 9)")
    return p


def register(parser: argparse.ArgumentParser) -> None:
    """For `robossm --help` only: robossm_ros.cli hands `robossm eval ...` straight to :func:`main`."""
    parser.set_defaults(func=lambda args: main([]))


def _checkpoints(specs: list[str]) -> list[tuple[str, str]]:
    from robossm_ros.models.checkpoint import read_checkpoint_info

    out = []
    for spec in specs:
        label, _, path = spec.rpartition("=")
        label = label or read_checkpoint_info(path)["name"]
        out.append((label, path))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--over-ros" in argv:
        from robossm_ros.nodes.eval_over_ros import main as over_ros_main

        return over_ros_main([a for a in argv if a != "--over-ros"])
    if "--offline" in argv:
        from robossm_ros.eval.offline import main as offline_main

        return offline_main([a for a in argv if a != "--offline"])
    args = build_parser().parse_args(argv)
    from robossm_ros.eval import presets as P
    from robossm_ros.eval.protocol import ResultsFile

    try:
        preset = P.get_preset(args.preset) if args.preset else None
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
    from robossm_ros.eval.protocol import Point
    from robossm_ros.eval.runner import evaluate
    from robossm_ros.models.checkpoint import load_policy, read_checkpoint_info
    from robossm_ros.sim import suites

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
                    videos=args.videos, tsne=args.tsne or (preset.tsne if preset else 0))


def _evaluate_swap(args, preset, out: Path, suite: str, tasks: list[str], ns, alphas, gammas):
    """The prompt swap (robossm_ros/eval/swap.py): each task with its own and a same-scene task's prompt."""
    from robossm_ros.eval import swap as S
    from robossm_ros.eval.runner import bags_by_task, evaluate
    from robossm_ros.models.checkpoint import load_policy
    from robossm_ros.sim import suites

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
                    videos=args.videos, tsne=args.tsne or preset.tsne, plan=plan)


def _warn_used_inits(path: Path, index: dict) -> None:
    """A resumed prompt swap whose earlier episodes started from init states demos generated since use."""
    from robossm_ros.eval.protocol import ResultsFile
    from robossm_ros.eval.swap import scene_of, scene_used_inits

    if not path.is_file():
        return
    used: dict[str, set[int]] = {}
    bad = set()
    for r in ResultsFile(path).rows:
        scene = scene_of(r["task"])
        if scene not in used:
            used[scene] = scene_used_inits(index, scene)
        if r.get("init_state") in used[scene]:
            bad.add((r["task"], r["init_state"]))
    if bad:
        print(f"robossm eval: warning: {len(bad)} (task, init state) pairs in {path} are now used by training "
              f"demonstrations of their scene (demos generated since?): {sorted(bad)[:5]}", file=sys.stderr)


def _write_grasp_report(rows: list[dict], out: Path, required: bool = False) -> int:
    """OUT/grasp.csv: per curve and prompt size, the failed and all episodes by where the gripper first
    closed (robossm_ros/eval/grasp.py)."""
    from robossm_ros.eval import grasp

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
    from robossm_ros.eval import report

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
