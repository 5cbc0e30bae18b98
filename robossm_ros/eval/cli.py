"""`robossm eval`: rollouts of a policy on a suite's unseen (test) tasks, in process or over ROS.

    robossm eval --checkpoint [LABEL=]PATH ... --bags DIR [--preset NAME | --suite S ...] --out DIR
    robossm eval --over-ros --checkpoint PATH --prompt-bags PATH ...   (sim_bridge_node + policy_node)
    robossm eval --report DIR [--preset NAME]                          (table + plot from episodes.jsonl)
    robossm eval --grasp-report DIR                                    (where the gripper first closed, per curve)
    robossm eval --preset libero_object_prompt_swap --checkpoint ... --bags TRAINING_BAGS   (right vs wrong prompt)
    robossm eval --offline --checkpoint [LABEL=]PATH ... --bags DIR    (prompted action error, no simulator)

One parser, built once: each way of evaluating (a :class:`Way`: in process, ``--offline``, and the ways
the entry point plugs in, ``--over-ros``) names the config dataclasses it runs on; every field of them is
an option (robossm_ros/config.py). A field several ways hold is one option, declared once, each way's
default applying when it is not given. An option of another way is refused.
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from robossm_ros import config as C
from robossm_ros.eval import grasp, offline, presets, report
from robossm_ros.eval import swap as S
from robossm_ros.eval.config import EvalConfig, OfflineConfig
from robossm_ros.eval.protocol import Point, ResultsFile
from robossm_ros.eval.runner import bags_by_task, evaluate
from robossm_ros.models.checkpoint import load_policy, read_checkpoint_info
from robossm_ros.models.conditioning import averaged_prefill_gamma
from robossm_ros.sim import suites
from robossm_ros.sim.render_detail import render_record


@dataclass(frozen=True)
class Way:
    """One way of evaluating that ``robossm eval`` offers.

    Args:
        flag: the option that picks it (``--offline``); "" for the default one (in-process rollouts).
        title: what it does: the flag's help, and the heading of its options in ``--help``.
        configs: the config dataclasses it runs on; their fields are its options.
        run: runs it on one instance of each of ``configs``; returns the exit code.
        errors: how its one-line errors start (default ``robossm eval FLAG``).
    """

    flag: str
    title: str
    configs: tuple[type, ...]
    run: Callable[..., int]
    errors: str = ""

    @property
    def name(self) -> str:
        return f"robossm eval {self.flag}".strip()

    def options(self) -> list[C.Option]:
        return [o for cls in self.configs for o in C.options(cls)]


def _help(uses: list[tuple[Way, C.Option]]) -> str:
    """The help of an option several ways take: each way's help and default, after its flag."""
    parts, first = [], uses[0][1].field.metadata["help"]
    for way, o in uses:
        text = o.help()
        if o.field.metadata["help"] == first and parts:
            text = text[len(first):].strip(" ()") or "likewise"
        parts.append(f"{way.flag}: {text}" if way.flag else text)
    return "; ".join(parts)


def register(parser: argparse.ArgumentParser, extra_ways: Sequence[Way] = ()) -> None:
    """Build ``robossm eval``'s parser: the options several ways take, then each way's own.

    Args:
        parser: the ``eval`` subparser.
        extra_ways: ways this package's core does not hold (``--over-ros``, from the ROS-side harness),
            plugged in by the entry point.
    """
    ways = (IN_PROCESS, OFFLINE, *extra_ways)
    parser.description = __doc__.splitlines()[0]
    parser.formatter_class = C.HelpFormatter
    pick = parser.add_mutually_exclusive_group()
    picked_by = {w.flag: pick.add_argument(w.flag, action="store_true", help=w.title).dest for w in ways if w.flag}
    uses: dict[str, list[tuple[Way, C.Option]]] = {}
    for w in ways:
        for o in w.options():
            uses.setdefault(o.name, []).append((w, o))
    shared = [n for n, u in uses.items() if len(u) > 1]
    group = parser.add_argument_group("options of several ways (each option says whose)")
    for name in shared:
        o = next((o for _, o in uses[name] if o.many), uses[name][0][1])  # a list where any way takes one
        kwargs = o.argparse_kwargs(required=False) | {"help": _help(uses[name]).replace("%", "%%")}
        group.add_argument(o.flag, **kwargs)
    for w in ways:
        group = parser.add_argument_group(f"{w.flag}: {w.title}" if w.flag else w.title)
        for o in w.options():
            if o.name not in shared:
                group.add_argument(o.flag, **o.argparse_kwargs(required=False))
    order = shared + [n for n in uses if n not in shared]
    parser.set_defaults(func=functools.partial(_run, ways, picked_by, uses, order))


def _one(way: Way, o: C.Option, value):
    """The single value of an option that takes a list in another way (``--prompt-demos 1,2,4``)."""
    if o.many or not isinstance(value, list):
        return value
    if len(value) != 1:
        raise ValueError(f"{way.flag} takes one {o.flag} value, got {value}")
    return value[0]


def _run(ways, picked_by, uses, order, args: argparse.Namespace) -> int:
    """Run the way the arguments pick on its configs; refuse the options of the others."""
    way = next((w for w in ways if w.flag and getattr(args, picked_by[w.flag])), ways[0])
    given = {n: getattr(args, n) for n in order if hasattr(args, n)}
    mine = {o.name: o for o in way.options()}
    foreign = [uses[n][0][1].flag for n in given if n not in mine]
    if foreign:
        print(f"robossm eval: {', '.join(foreign)}: not an option of {way.flag or 'the in-process evaluation'}",
              file=sys.stderr)
        return 2
    required = [o for o in mine.values() if o.required]
    if any(o.name not in given for o in required):
        are = "are" if len(required) > 1 else "is"
        print(f"{way.name}: {' and '.join(o.flag for o in required)} {are} required", file=sys.stderr)
        return 2
    try:
        values = {n: _one(way, mine[n], v) for n, v in given.items()}
        configs = [C.build(cls, values) for cls in way.configs]
    except ValueError as exc:
        print(f"{way.errors or way.name}: {exc}", file=sys.stderr)
        return 1
    return int(way.run(*configs) or 0)


def _checkpoints(specs: list[str]) -> list[tuple[str, str]]:
    out = []
    for spec in specs:
        label, _, path = spec.rpartition("=")
        label = label or read_checkpoint_info(path)["name"]
        out.append((label, path))
    return out


# ------------------------------------------------------------------------------------ in process
def run_in_process(cfg: EvalConfig) -> int:
    """Rollouts in LIBERO in this process (or its simulator workers); or only their reports."""
    try:
        preset = presets.get_preset(cfg.preset) if cfg.preset else None
    except KeyError as exc:
        print(f"robossm eval: {exc.args[0]}", file=sys.stderr)
        return 2
    # without a preset the plot's x axis is the swept option: gamma, else dilation, else N
    plan = preset or replace(presets.PLAIN, x="gamma" if cfg.gamma else "dilation" if cfg.dilation else "prompt_demos")
    if cfg.grasp_report:
        out = Path(cfg.grasp_report)
        return _write_grasp_report(ResultsFile(out / "episodes.jsonl").rows, out, required=True)
    out = Path(cfg.out or cfg.report or f"results/{cfg.preset or 'eval'}")
    if cfg.report:
        rows = ResultsFile(out / "episodes.jsonl").rows
        return _write_report(rows, plan.x, plan.title, out)
    if not cfg.checkpoint or not cfg.bags:
        print("robossm eval: --checkpoint and --bags are required", file=sys.stderr)
        return 2
    try:
        # every input is read inside this block (checkpoints' config.json first of all): a missing,
        # invalid or future-format checkpoint, an unknown suite or too few bags is one line, not a traceback
        res = _evaluate(cfg, plan, out)
    except (ValueError, FileNotFoundError, KeyError) as exc:  # CheckpointError and BagError are ValueErrors
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"robossm eval: {msg}", file=sys.stderr)
        return 1
    return _write_report(res.rows, plan.x, plan.title, out)


def _evaluate(cfg: EvalConfig, plan: presets.Preset, out: Path):
    """The evaluation points of ``cfg`` (checkpoints x tasks x N x alpha x gamma x seed), evaluated; a field
    of ``cfg`` left None takes the ``plan``'s (the preset's) value."""
    cfg = replace(cfg, suite=cfg.suite or plan.suite, seeds=cfg.seeds or list(plan.seeds),
                  episodes=plan.episodes if cfg.episodes is None else cfg.episodes, tsne=cfg.tsne or plan.tsne)
    tasks = cfg.tasks or suites.list_tasks(cfg.suite, plan.split)
    ns = cfg.prompt_demos or list(plan.prompt_demos)
    alphas = cfg.dilation or list(plan.dilation)
    gammas = cfg.gamma or list(plan.gamma)
    if plan.prompt_swap:
        return _evaluate_swap(cfg, plan, out, tasks, ns, alphas, gammas)
    if cfg.init_states or cfg.tasks_per_scene is not None:
        raise ValueError("--init-states and --tasks-per-scene belong to the prompt swap "
                         "(--preset libero_object_prompt_swap)")
    points = []
    for label, ckpt in _checkpoints(cfg.checkpoint):
        info = read_checkpoint_info(ckpt)
        # the weights too, once, here: a truncated, pickled or NaN checkpoint fails now with its name,
        # not in a worker after the simulator is built
        load_policy(ckpt)
        if not info["config"]["use_prompts"]:
            n_grid = [0]  # MTL: no prompt
        elif plan.match_train:
            n_grid = [int(info["extra"].get("train_prompt_demos", ns[0]))]
        else:
            n_grid = ns
        for task in tasks:
            for n in n_grid:
                for a in alphas:
                    for g in gammas:
                        pg = (averaged_prefill_gamma(g, n, int(info["extra"].get("train_prompt_demos", n)))
                              if cfg.prompt_average else 0.0)
                        for seed in cfg.seeds:
                            points.append(Point(label, ckpt, cfg.suite, task, n, a, g, seed,
                                                prefill_gamma=0.0 if pg == g else pg))
    out.mkdir(parents=True, exist_ok=True)
    record = asdict(cfg) | render_record(cfg.render_detail) | {"tasks": tasks}
    (out / "config.json").write_text(json.dumps(record, indent=1, default=str))
    return _run_points(cfg, points, out / "episodes.jsonl")


def _run_points(cfg: EvalConfig, points: list[Point], results: Path, plan=None):
    """Evaluate ``points`` with the episode settings of ``cfg`` (and a prompt swap's ``plan``)."""
    return evaluate(points, cfg.bags, results, episodes=cfg.episodes, workers=cfg.workers, threads=cfg.threads,
                    device=cfg.device, max_steps=cfg.max_steps, partial_credit=suites.uses_partial_credit(cfg.suite),
                    videos=cfg.videos, tsne=cfg.tsne, plan=plan, render_detail=cfg.render_detail)


def _evaluate_swap(cfg: EvalConfig, preset: presets.Preset, out: Path, tasks: list[str], ns, alphas, gammas):
    """The prompt swap (robossm_ros/eval/swap.py): each task with its own and a same-scene task's prompt."""
    k = preset.tasks_per_scene if cfg.tasks_per_scene is None else cfg.tasks_per_scene
    scene_tasks = suites.list_tasks(cfg.suite, "train")
    if not cfg.tasks or cfg.tasks_per_scene is not None:  # --tasks alone: exactly those
        tasks = S.per_scene(tasks, k)
    pairs = S.swap_pairs(tasks, scene_tasks)
    init_range = S.parse_ranges(cfg.init_states) if cfg.init_states else None
    ckpts = _checkpoints(cfg.checkpoint)
    for _, ckpt in ckpts:
        load_policy(ckpt)  # every checkpoint's weights up front: a bad one fails here, naming it
    points = S.swap_points(ckpts, cfg.suite, pairs, ns, alphas, gammas, cfg.seeds)
    index = bags_by_task(cfg.bags)
    plan = S.plan_swap(points, index, cfg.episodes, init_range)
    inits = {}
    for point, _, init, _ in plan:
        inits.setdefault(point.task, []).append(init)
    res_path = out / "episodes.jsonl"
    out.mkdir(parents=True, exist_ok=True)
    _warn_used_inits(res_path, index)
    (out / "config.json").write_text(json.dumps(
        asdict(cfg) | render_record(cfg.render_detail) | {"tasks": tasks, "pairs": pairs, "prompt_demos": ns,
                       "episode_init_states": {t: sorted(set(v)) for t, v in inits.items()}}, indent=1, default=str))
    return _run_points(cfg, points, res_path, plan)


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
def run_offline(cfg: OfflineConfig) -> int:
    """The prompted action error on recorded demos (:mod:`robossm_ros.eval.offline`); or its report."""
    title = offline.title(cfg.suite, cfg.other_prompt)
    if cfg.report:
        if not (Path(cfg.report) / "queries.csv").is_file():
            print(f"robossm eval --offline: no {Path(cfg.report) / 'queries.csv'}", file=sys.stderr)
            return 1
        saved_path = Path(cfg.report) / "config.json"
        if saved_path.is_file():  # the title of the run it summarises
            saved = json.loads(saved_path.read_text())
            title = offline.title(saved.get("suite", cfg.suite), saved.get("other_prompt", "task"))
        offline.report(Path(cfg.report), title)
        return 0
    if not cfg.checkpoint or not cfg.bags:
        print("robossm eval --offline: --checkpoint and --bags are required", file=sys.stderr)
        return 1
    torch.set_num_threads(max(1, cfg.threads))
    scene = cfg.other_prompt == "scene"
    out = Path(cfg.out or ("results/libero_object_offline_same_scene" if scene else "results/libero_object_offline"))
    try:
        tasks = cfg.tasks or suites.list_tasks(cfg.suite, "train" if scene else "test")
        query_inits = S.parse_ranges(cfg.query_init_states) if cfg.query_init_states else None
        rows = offline.offline_sweep(_checkpoints(cfg.checkpoint), cfg.bags, tasks, cfg.prompt_demos,
                                     cfg.queries, cfg.seed, other_prompt=cfg.other_prompt,
                                     query_inits=query_inits, skip_missing=scene and not cfg.tasks)
        tasks = list(dict.fromkeys(r["task"] for r in rows)) or tasks
    except (ValueError, FileNotFoundError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"robossm eval --offline: {msg}", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(cfg) | {"tasks": tasks}, indent=1) + "\n")
    offline.write_csv(rows, out / "queries.csv")
    offline.report(out, title)
    return 0


IN_PROCESS = Way("", "rollouts in LIBERO, in process (the default)", (EvalConfig,), run_in_process)
OFFLINE = Way("--offline", "prompted action error on recorded demos, no simulator", (OfflineConfig,), run_offline)
