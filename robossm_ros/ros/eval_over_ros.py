"""``robossm eval --over-ros``: evaluate a policy through the real nodes, over DDS on loopback.

Starts ``sim_bridge_node`` and ``policy_node`` as processes (resolved like ``ros2 run``, see
:mod:`robossm_ros.ros.launcher`), configures and activates the policy node through its lifecycle
transitions (deactivate and shutdown at the end), runs K episodes of one task from consecutive LIBERO init states
with a prompt of N demonstration bags, and prints the per-episode outcomes and the success rate as
JSON. In ``lockstep`` mode the result equals the in-process evaluation
(:func:`robossm_ros.eval.rollout.run_episode`) for the same checkpoint, prompt and init states:
the bridge advances one step per action answering its latest observation, and calls the policy's
``~/reset`` before each episode's first observation. ``--compare-in-process`` runs that in-process
evaluation too and reports whether every episode matched.

ROS-free at import (rclpy is imported when a run starts), so the ``robossm`` CLI can register it:
:data:`WAY` is the ``--over-ros`` way of ``robossm eval`` (its own options, :func:`run_from_args`).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any


from robossm_ros.data.bag_discovery import find_bags
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.eval.cli import Way
from robossm_ros.data.policy_io import ActionDigest
from robossm_ros.eval.rollout import run_episode
from robossm_ros.eval.runner import language_of
from robossm_ros.jsonl import append_jsonl
from robossm_ros.models.checkpoint import checkpoint_image_size, load_policy, resolve_checkpoint
from robossm_ros.models.conditioning import prompt_state, task_language
from robossm_ros.ros.launcher import Launcher
from robossm_ros.sim import suites
from robossm_ros.sim.libero_env import LiberoEnv
from robossm_ros.sim.render_detail import RENDER_DETAIL, check_render_detail

from robossm_ros.data.policy_io import MODES
COMPARED = ("init_state", "success", "steps", "score")  # fields in-process and over-ROS must share


@dataclass
class OverRosConfig:
    """One evaluation over ROS."""

    checkpoint: str
    """Policy checkpoint (RoboSSM or ICRT; the node reads the model type from it)."""
    prompt_bags: list[str]
    """Bag files, directories of bags or globs; the prompt is the first ``prompt_demos`` bags found."""
    suite: str = "libero_object"
    """Task suite (suites.yaml) or LIBERO benchmark name."""
    task: str = ""
    """LIBERO task name; "" = the suite's first test task."""
    prompt_demos: int = 0
    """N: how many of the bags found form the prompt (sorted by path); 0 = all."""
    episodes: int = 1
    """K: episodes to run, from K consecutive LIBERO init states starting at ``init_state``."""
    init_state: int = -1
    """First LIBERO init state; -1 = the first from which no prompt bag was recorded, so the policy
    is never tested on the very scene its prompt shows."""
    max_steps: int = 0
    """Episode limit; 0 = the suite's."""
    image_size: int = 0
    """Camera resolution of the bridge; 0 = the checkpoint's (``encoder.image_size``). Another value than
    the checkpoint's is an error (every frame would be dropped as malformed)."""
    mode: str = "lockstep"
    """lockstep (deterministic, equals in-process) or realtime (20 Hz, a missing action holds still)."""
    gamma: float = 1.0
    """Test-time beta-scaling."""
    device: str = "cpu"
    """Torch device of the policy node."""
    seed: int = 0
    """Simulator reset seed (LiberoEnv)."""
    render_detail: str = RENDER_DETAIL
    """What the simulator's cameras draw: full or fast (robossm_ros.sim.render_detail; same physics)."""
    install: str | None = None
    """colcon install base of robossm_ros (default: $ROBOSSM_INSTALL, ./install, or AMENT_PREFIX_PATH)."""
    startup_timeout_s: float = 300.0
    """How long the nodes may take to load (checkpoint, bags, prefill, simulator)."""
    episode_timeout_s: float = 0.0
    """Wall-clock limit per episode; 0 = 3 s per step + 60 s."""
    video_dir: str | None = None
    """Write one GIF of the agentview camera per episode here."""
    episodes_jsonl: str | None = None
    """Append each episode's record here as one JSON line the moment it finishes, so a run killed in
    episode k keeps episodes 1..k-1; default ``<log_dir>/episodes.jsonl``."""
    log_dir: str | None = None
    """Node logs (default: a temporary directory, printed)."""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.prompt_demos < 0 or self.init_state < -1 or self.max_steps < 0:
            raise ValueError(f"prompt_demos and max_steps must be >= 0 and init_state >= -1, got "
                             f"{self.prompt_demos}, {self.max_steps}, {self.init_state}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not self.prompt_bags:
            raise ValueError("prompt_bags must name at least one bag, directory or glob")
        if self.image_size < 0:
            raise ValueError(f"image_size must be > 0 (or 0: the checkpoint's), got {self.image_size}")
        check_render_detail(self.render_detail)


def resolve_image_size(cfg: OverRosConfig) -> int:
    """The camera resolution to render: the checkpoint's encoder.image_size.

    Raises:
        CheckpointError: the checkpoint cannot be read; ValueError: ``cfg.image_size`` is set and differs.
    """
    size = checkpoint_image_size(cfg.checkpoint)
    if cfg.image_size and cfg.image_size != size:
        raise ValueError(f"--image-size {cfg.image_size}, but {resolve_checkpoint(cfg.checkpoint)} takes "
                         f"{size}x{size} images (leave --image-size out to use the checkpoint's)")
    return size


def resolve_prompt(cfg: OverRosConfig) -> list[str]:
    """The bag paths of the prompt: the first ``prompt_demos`` bags found (all if 0).

    Raises:
        BagError: a source matches nothing; ValueError: fewer bags than ``prompt_demos``.
    """
    # absolute paths: the node process and this one must read (and order) the same bags
    bags = [str(Path(b).resolve()) for b in find_bags(cfg.prompt_bags)]
    if cfg.prompt_demos:
        if len(bags) < cfg.prompt_demos:
            raise ValueError(f"prompt_demos={cfg.prompt_demos} but only {len(bags)} bags found in {cfg.prompt_bags}")
        bags = bags[: cfg.prompt_demos]
    return bags


def resolve_init_states(cfg: OverRosConfig, bags: list[str]) -> list[int]:
    """The K init states to run: ``init_state`` onwards, or (-1) from the first one that no prompt
    bag came from, skipping the prompt's init states."""
    if cfg.init_state >= 0:
        return [cfg.init_state + k for k in range(cfg.episodes)]
    used = set()
    for b in bags:
        info = summarize_bag(b).info
        if info is not None:
            used.add(int(info.init_state_index))
    out, i = [], 0
    while len(out) < cfg.episodes:
        if i not in used:
            out.append(i)
        i += 1
    return out


def resolve_task(cfg: OverRosConfig) -> str:
    return cfg.task or suites.get_suite(cfg.suite).test_tasks[0]


# ------------------------------------------------------------------------------------ over ROS
def run_over_ros(cfg: OverRosConfig, progress=print) -> dict[str, Any]:
    """Run the evaluation through the two node processes; return the results record.

    Raises:
        RuntimeError: a node died or did not come up (with the tail of its log).
        TimeoutError: an episode did not finish within its time limit.
    """
    # deferred: rclpy, imported when a run starts, so that this module (and the `robossm` CLI) loads without ROS
    from robossm_ros.ros.orchestrator import Orchestrator

    image_size = resolve_image_size(cfg)
    cfg = replace(cfg, image_size=image_size)  # the record shows the size actually rendered
    bags = resolve_prompt(cfg)
    task = resolve_task(cfg)
    inits = resolve_init_states(cfg, bags)
    with Launcher(install=cfg.install, log_dir=cfg.log_dir) as launch:
        episodes_path = Path(cfg.episodes_jsonl) if cfg.episodes_jsonl else launch.log_dir / "episodes.jsonl"
        progress(f"domain {launch.domain_id}, node logs in {launch.log_dir}; episodes appended to {episodes_path}")
        policy = launch.start("policy_node", params={
            "checkpoint": str(resolve_checkpoint(cfg.checkpoint).resolve()), "prompt_bags": bags,
            "mode": "lockstep" if cfg.mode == "lockstep" else "realtime", "gamma": float(cfg.gamma),
            "device": cfg.device, "instruction": language_of(cfg.suite, task),
            "autostart": False})  # the orchestrator configures and activates it (lifecycle transitions)
        bridge = launch.start("sim_bridge_node", params={
            "suite": cfg.suite, "task": task, "image_size": image_size, "seed": int(cfg.seed),
            "render_detail": cfg.render_detail, "max_steps": int(cfg.max_steps), "mode": cfg.mode, "autostart": False,
            "init_state": int(inits[0]), "policy_reset_service": "/policy_node/reset"})
        with Orchestrator(launch.domain_id, [policy, bridge], cfg.video_dir) as orch:
            t0 = time.monotonic()
            orch.wait_ready(cfg.startup_timeout_s)
            progress(f"nodes ready in {time.monotonic() - t0:.1f} s; prompt of {len(bags)} bags; task {task}")
            outcomes = []
            for k, init in enumerate(inits):
                out = orch.run_episode(k, init, cfg.episode_timeout_s or _default_timeout(cfg))
                outcomes.append(out)
                # at once, as the in-process evaluation does: a run killed later keeps this episode
                append_jsonl(episodes_path, {"how": "ros", "task": task, "checkpoint": cfg.checkpoint,
                                             "prompt": bags, "mode": cfg.mode, "gamma": cfg.gamma,
                                             "render_detail": cfg.render_detail, **out})
                progress(f"episode {k + 1}/{cfg.episodes} init {init}: success={out['success']} "
                         f"steps={out['steps']} ({out['wall_s']:.1f} s)")
            orch.finish()  # deactivate, then shut the policy node down (it exits)
    return _record(cfg, task, bags, outcomes, "ros")


def _default_timeout(cfg: OverRosConfig) -> float:
    steps = cfg.max_steps or suites.max_steps(cfg.suite)
    return 3.0 * steps + 60.0


# ------------------------------------------------------------------------------------ in process
def run_in_process(cfg: OverRosConfig, progress=print) -> dict[str, Any]:
    """The same evaluation without ROS: :func:`robossm_ros.eval.rollout.run_episode` per init state."""
    bags = resolve_prompt(cfg)
    task = resolve_task(cfg)
    policy = load_policy(cfg.checkpoint, device=cfg.device)
    language = task_language(policy, language_of(cfg.suite, task))  # what the node gets as `instruction`
    prompt = [read_episode(b) for b in bags] if policy.config.use_prompts else []  # node order; MTL: none
    state = prompt_state(policy, prompt, language, gamma=cfg.gamma)
    cfg = replace(cfg, image_size=resolve_image_size(cfg))
    env = LiberoEnv(cfg.suite, task, image_size=cfg.image_size, cameras=True, seed=cfg.seed,
                    max_steps=cfg.max_steps or None, render_detail=cfg.render_detail)
    outcomes = []
    try:
        for k, init in enumerate(resolve_init_states(cfg, bags)):
            recorder = _ActionDigest(policy)
            out = run_episode(env, recorder, state, init, gamma=cfg.gamma,
                              partial_credit=suites.uses_partial_credit(cfg.suite))
            out.update(episode=k, actions_sha256=recorder.hexdigest())
            outcomes.append(out)
            progress(f"in-process episode {k + 1}/{cfg.episodes}: success={out['success']} steps={out['steps']}")
    finally:
        env.close()
    return _record(cfg, task, bags, outcomes, "in_process")


class _ActionDigest:
    """Wraps a policy; hashes each action as the simulator receives it, as the bridge does."""

    def __init__(self, policy):
        self.policy = policy
        self._digest = ActionDigest()

    def step(self, obs, state, **kwargs):
        action, state = self.policy.step(obs, state, **kwargs)
        self._digest.update(action)
        return action, state

    def hexdigest(self) -> str:
        return self._digest.hexdigest()


# ------------------------------------------------------------------------------------ results
def _record(cfg: OverRosConfig, task: str, bags: list[str], outcomes: list[dict], how: str) -> dict[str, Any]:
    n = len(outcomes)
    return {
        "how": how, "config": asdict(cfg), "task": task, "prompt": bags,
        "success_rate": sum(bool(o["success"]) for o in outcomes) / n,
        "mean_score": sum(float(o["score"]) for o in outcomes) / n,
        "episodes": outcomes,
    }


def compare(ros: dict, local: dict) -> list[str]:
    """Differences between two result records, episode by episode (empty = identical outcomes)."""
    diffs = []
    for a, b in zip(ros["episodes"], local["episodes"]):
        for key in COMPARED + ("actions_sha256",):
            if a.get(key) != b.get(key):
                diffs.append(f"episode {b['episode']} (init {b['init_state']}): {key} over ROS "
                             f"{a.get(key)!r} != in process {b.get(key)!r}")
    if len(ros["episodes"]) != len(local["episodes"]):
        diffs.append(f"{len(ros['episodes'])} episodes over ROS, {len(local['episodes'])} in process")
    return diffs


# ------------------------------------------------------------------------------------ CLI
def add_arguments(p) -> list[argparse.Action]:
    """The options only ``robossm eval --over-ros`` takes (those it shares, ``--checkpoint``, ``--suite``,
    ``--prompt-demos``, ... are ``robossm eval``'s, see :data:`WAY`); returns them."""
    return [
        p.add_argument("--prompt-bags", nargs="+", metavar="PATH",
                       help="bag files, directories of bags or globs (required)"),
        p.add_argument("--task", default="", help="LIBERO task name (default: the suite's first test task)"),
        p.add_argument("--init-state", type=int, default=-1,
                       help="first LIBERO init state (default: the first no prompt bag came from)"),
        p.add_argument("--image-size", type=int, default=0,
                       help="camera resolution (default: the checkpoint's; another value is an error)"),
        p.add_argument("--mode", choices=MODES, default="lockstep"),
        p.add_argument("--install", default=None,
                       help="colcon install base (default: $ROBOSSM_INSTALL or ./install)"),
        p.add_argument("--video-dir", default=None, help="write a GIF of the agentview camera per episode here"),
        p.add_argument("--log-dir", default=None, help="directory for the node logs"),
        p.add_argument("--episodes-jsonl", default=None, metavar="PATH",
                       help="append each finished episode here as one JSON line (default: OUT with suffix "
                            ".episodes.jsonl when --out is given, else LOG_DIR/episodes.jsonl)"),
        p.add_argument("--compare-in-process", action="store_true",
                       help="also run the in-process evaluation and fail unless every episode matches"),
    ]


def _one(values: list, flag: str):
    """The single value of a shared option that takes a list elsewhere (``--prompt-demos 1,2,4``)."""
    if len(values) != 1:
        raise ValueError(f"--over-ros takes one {flag} value, got {values}")
    return values[0]


def config_from_args(args: argparse.Namespace) -> OverRosConfig:
    """Raises: ValueError: several --checkpoint, --prompt-demos or --gamma values, or a bad value."""
    return OverRosConfig(
        checkpoint=_one(args.checkpoint, "--checkpoint"), prompt_bags=list(args.prompt_bags),
        prompt_demos=_one(args.prompt_demos, "--prompt-demos"), suite=args.suite, task=args.task,
        episodes=args.episodes, init_state=args.init_state, max_steps=args.max_steps, image_size=args.image_size,
        mode=args.mode, gamma=_one(args.gamma, "--gamma"), device=args.device, seed=args.seed,
        render_detail=args.render_detail, install=args.install, video_dir=args.video_dir, log_dir=args.log_dir,
        episodes_jsonl=args.episodes_jsonl or (
            str(Path(args.out).with_suffix(".episodes.jsonl")) if args.out else None))


def run_from_args(args: argparse.Namespace) -> int:
    """Run from parsed arguments; prints the results JSON; returns an exit code."""
    if not args.checkpoint or not args.prompt_bags:
        print("robossm eval --over-ros: --checkpoint and --prompt-bags are required", file=sys.stderr)
        return 2

    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    def on_sigterm(signum, frame):  # stop like Ctrl-C: the launcher then stops both nodes cleanly
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        result = run_over_ros(cfg, progress)
        if args.compare_in_process:
            local = run_in_process(cfg, progress)
            result["in_process"] = local
            result["differences"] = compare(result, local)
    except (ValueError, RuntimeError, TimeoutError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: interrupted; the nodes were stopped, finished episodes are in the episodes JSONL "
              "named above", file=sys.stderr)
        return 130
    text = json.dumps(result, indent=2)
    print(text)
    wins = sum(bool(e["success"]) for e in result["episodes"])
    progress(f"{result['task']}: {wins}/{len(result['episodes'])} episodes succeeded over ROS "
             f"({cfg.mode}, prompt of {len(result['prompt'])} bags, mean score {result['mean_score']:.2f})")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    if args.compare_in_process and result["differences"]:
        print("error: over-ROS outcomes differ from in-process:\n  " + "\n  ".join(result["differences"]),
              file=sys.stderr)
        return 1
    return 0


WAY = Way(
    "--over-ros", "the same episodes through sim_bridge_node + policy_node over DDS (the ROS-side harness)",
    add_arguments, frozenset({"checkpoint", "suite", "prompt_demos", "gamma", "episodes", "max_steps", "device",
                              "seed", "out", "render_detail"}),
    run_from_args,
    defaults={"suite": "libero_object", "prompt_demos": [0], "gamma": [1.0], "episodes": 1, "max_steps": 0,
              "seed": 0})
