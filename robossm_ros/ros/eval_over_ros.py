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

The nodes run on a domain no other process of the host uses (``--domain-id``, or a free one) and in a
namespace of their own (``/robossm_eval_<hex>``), so the run drives only its own nodes. A node that stalls
(silent on ``diagnostics`` for ``--stall-timeout-s``, its process stopped, or the episode's step stuck for
three times that) ends the run: the episode is appended to the episodes JSONL with ``reason: "stalled"``
beside the ones before it, and the run stops with one line naming the node. It stops rather than waits
for the node to come back because the episode is lost either way (a stalled lockstep episode is not the
in-process one any more), and a node that froze once is no node to go on measuring.

ROS-free at import (rclpy is imported when a run starts), so the ``robossm`` CLI can register it:
:data:`WAY` is the ``--over-ros`` way of ``robossm eval``: its options are the fields of
:class:`OverRosConfig` and :class:`OverRosOutput`.
"""
from __future__ import annotations

import json
import secrets
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any


from robossm_ros.config import FieldError, Range, check_fields, option
from robossm_ros.data.bag_discovery import find_bags
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.eval.cli import Way
from robossm_ros.data.policy_io import ActionDigest
from robossm_ros.eval.rollout import run_episode
from robossm_ros.eval.runner import language_of
from robossm_ros.jsonl import append_jsonl
from robossm_ros.models.checkpoint import (checkpoint_image_size, load_policy, read_checkpoint_info,
                                           resolve_checkpoint, test_gamma)
from robossm_ros.models.conditioning import prompt_state, task_language
from robossm_ros.ros.launcher import Launcher
from robossm_ros.ros.liveness import STALL_S, Stalled
from robossm_ros.sim import suites
from robossm_ros.sim.libero_env import LiberoEnv
from robossm_ros.sim.render_detail import render_detail_option, render_record
from robossm_ros.sim.suites import DEFAULT_SUITE

from robossm_ros.data.policy_io import MODES
COMPARED = ("init_state", "success", "steps", "score")  # fields in-process and over-ROS must share


@dataclass
class OverRosConfig:
    """One evaluation over ROS; ``robossm eval --over-ros`` takes its fields as options."""

    checkpoint: str = option(help="policy checkpoint (RoboSSM or ICRT; the node reads the model type from it)")
    prompt_bags: list[str] = option(metavar="PATH",
                                    help="bag files, directories of bags or globs; the prompt is the first "
                                         "--prompt-demos bags found")
    suite: str = option(DEFAULT_SUITE, help="task suite (suites.yaml) or LIBERO benchmark name")
    task: str = option("", help="LIBERO task name (default: the suite's first test task)")
    prompt_demos: int = option(0, range=(0, None),
                               help="N: how many of the bags found form the prompt (sorted by path); 0 = all")
    episodes: int = option(1, range=(1, None), metavar="K",
                           help="K: episodes to run, from K consecutive LIBERO init states from --init-state")
    init_state: int = option(-1, range=(-1, None),
                             help="first LIBERO init state; -1 = the first from which no prompt bag was recorded, "
                                  "so the policy is never tested on the very scene its prompt shows")
    max_steps: int = option(0, range=(0, None), help="episode limit; 0 = the suite's")
    image_size: int = option(0, range=(0, None),
                             help="camera resolution of the bridge; 0 = the checkpoint's (encoder.image_size); "
                                  "another value than the checkpoint's is an error (every frame would be dropped "
                                  "as malformed)")
    mode: str = option("lockstep", choices=MODES,
                       help="lockstep (deterministic, equals in-process) or realtime (20 Hz, a missing action "
                            "holds still)")
    gamma: float = option(0.0, range=Range(0, 1), help="test-time beta-scaling in (0, 1]; 0: the checkpoint's own "
                                                       "(its extra.test_gamma, 1 where it records none)")
    device: str = option("cpu", help="torch device of the policy node")
    seed: int = option(0, help="simulator reset seed (LiberoEnv)")
    render_detail: str = render_detail_option("with every episode")
    install: str | None = option(None, help="colcon install base of robossm_ros (default: $ROBOSSM_INSTALL, "
                                            "./install, or AMENT_PREFIX_PATH)")
    startup_timeout_s: float = option(300.0, range=Range(0, None, lo_open=True),
                                      help="how long the nodes may take to load (checkpoint, bags, prefill, "
                                           "simulator)")
    episode_timeout_s: float = option(0.0, range=(0, None),
                                      help="wall-clock limit per episode (the last resort: a stalled node is "
                                           "reported sooner, see --stall-timeout-s); 0 = 3 s per step + 60 s")
    stall_timeout_s: float = option(STALL_S, range=Range(0, None, lo_open=True),
                                    help="a node not heard on its diagnostics (each sends them every second) or "
                                         "whose process is stopped for this long, or an episode whose step does "
                                         "not advance for 3 times this long, ends the run as stalled")
    domain_id: int = option(-1, range=(-1, 232),
                            help="ROS_DOMAIN_ID of the nodes; -1 = a free one (leased, and used by no other "
                                 "process of this host); a domain in use is refused, naming who uses it")
    video_dir: str | None = option(None, help="write one GIF of the agentview camera per episode here")
    episodes_jsonl: str | None = option(None, metavar="PATH",
                                        help="append each episode's record here as one JSON line the moment it "
                                             "finishes, so a run killed in episode k keeps episodes 1..k-1 "
                                             "(default: OUT with suffix .episodes.jsonl when --out is given, else "
                                             "LOG_DIR/episodes.jsonl)")
    log_dir: str | None = option(None, help="directory for the node logs (default: a temporary one, printed)")

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.prompt_bags:
            raise FieldError("prompt_bags", self.prompt_bags, "at least one bag, directory or glob")


@dataclass
class OverRosOutput:
    """What ``robossm eval --over-ros`` does with the results besides printing them."""

    out: str | None = option(None, help="also write the results JSON to this file")
    compare_in_process: bool = option(False, help="also run the in-process evaluation and fail unless every "
                                                  "episode matches")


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


def resolve_gamma(cfg: OverRosConfig) -> float:
    """The beta-scaling to run at: ``cfg.gamma``, or for 0 the checkpoint's own (read from its config.json;
    the same rule policy_node applies, robossm_ros.models.conditioning.serving_gamma)."""
    return float(cfg.gamma) if cfg.gamma else test_gamma(read_checkpoint_info(cfg.checkpoint))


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
        RuntimeError: a node died or did not come up (with the tail of its log), a node stalled (one line;
            the episode is recorded as stalled first), or the domain is in use (one line naming who uses it).
        TimeoutError: an episode did not finish within its time limit.
    """
    # deferred: rclpy, imported when a run starts, so that this module (and the `robossm` CLI) loads without ROS
    from robossm_ros.ros.orchestrator import Orchestrator

    image_size = resolve_image_size(cfg)
    # the record shows the size actually rendered and the gamma actually served
    cfg = replace(cfg, image_size=image_size, gamma=resolve_gamma(cfg))
    bags = resolve_prompt(cfg)
    task = resolve_task(cfg)
    inits = resolve_init_states(cfg, bags)
    try:
        launcher = Launcher(install=cfg.install, log_dir=cfg.log_dir,
                            domain_id=None if cfg.domain_id < 0 else cfg.domain_id)
    except RuntimeError as exc:  # DomainInUse (someone else's nodes on it), or leased by another run
        raise RuntimeError(f"{exc}; pick another with --domain-id N, or leave --domain-id out for a free one") from None
    ns = f"/robossm_eval_{secrets.token_hex(3)}"  # this run's nodes only, even on a shared domain
    with launcher as launch:
        episodes_path = Path(cfg.episodes_jsonl) if cfg.episodes_jsonl else launch.log_dir / "episodes.jsonl"
        progress(f"domain {launch.domain_id}, namespace {ns}, node logs in {launch.log_dir}; episodes appended to "
                 f"{episodes_path}")
        policy = launch.start("policy_node", remaps={"__ns": ns}, params={
            "checkpoint": str(resolve_checkpoint(cfg.checkpoint).resolve()), "prompt_bags": bags,
            "mode": "lockstep" if cfg.mode == "lockstep" else "realtime", "gamma": float(cfg.gamma),
            "device": cfg.device, "instruction": language_of(cfg.suite, task),
            "autostart": False})  # the orchestrator configures and activates it (lifecycle transitions)
        bridge = launch.start("sim_bridge_node", remaps={"__ns": ns}, params={
            "suite": cfg.suite, "task": task, "image_size": image_size, "seed": int(cfg.seed),
            "render_detail": cfg.render_detail, "max_steps": int(cfg.max_steps), "mode": cfg.mode, "autostart": False,
            "init_state": int(inits[0]), "policy_reset_service": f"{ns}/policy_node/reset"})
        with Orchestrator(launch.domain_id, [policy, bridge], cfg.video_dir, namespace=ns,
                          stall_s=cfg.stall_timeout_s) as orch:
            t0 = time.monotonic()
            orch.wait_ready(cfg.startup_timeout_s)
            progress(f"nodes ready in {time.monotonic() - t0:.1f} s; prompt of {len(bags)} bags; task {task}")
            outcomes = []
            head = {"how": "ros", "task": task, "checkpoint": cfg.checkpoint, "prompt": bags, "mode": cfg.mode,
                    "gamma": cfg.gamma, **render_record(cfg.render_detail)}
            for k, init in enumerate(inits):
                t_episode = time.monotonic()
                try:
                    out = orch.run_episode(k, init, cfg.episode_timeout_s or _default_timeout(cfg))
                except Stalled as exc:
                    append_jsonl(episodes_path, {**head, **stalled_record(k, init, exc, orch,
                                                                           time.monotonic() - t_episode)})
                    raise RuntimeError(f"{exc}, in episode {k + 1}/{cfg.episodes} (init state {init}): recorded as "
                                       f"stalled in {episodes_path} after the {k} finished before it; the nodes "
                                       "were stopped") from None
                outcomes.append(out)
                # at once, as the in-process evaluation does: a run killed later keeps this episode
                append_jsonl(episodes_path, {**head, **out})
                progress(f"episode {k + 1}/{cfg.episodes} init {init}: success={out['success']} "
                         f"steps={out['steps']} ({out['wall_s']:.1f} s)")
            orch.finish()  # deactivate, then shut the policy node down (it exits)
    return _record(cfg, task, bags, outcomes, "ros")


def stalled_record(k: int, init: int, exc: Stalled, orch, wall_s: float) -> dict[str, Any]:
    """The per-episode record of an episode a stalled node ended: no success, the steps the bridge last
    reported, ``reason`` "stalled" and which node and why."""
    bridge = orch.heartbeats.last.get("sim_bridge_node", {})
    steps = int(bridge["step"]) if str(bridge.get("episode")) == str(k) and bridge.get("step", "").isdigit() else 0
    return {"episode": k, "init_state": int(init), "success": False, "score": 0.0, "steps": steps,
            "reason": "stalled", "stalled_node": exc.node, "stall": exc.kind, "detail": str(exc),
            "wall_s": round(wall_s, 3)}


def _default_timeout(cfg: OverRosConfig) -> float:
    steps = cfg.max_steps or suites.max_steps(cfg.suite)
    return 3.0 * steps + 60.0


# ------------------------------------------------------------------------------------ in process
def run_in_process(cfg: OverRosConfig, progress=print) -> dict[str, Any]:
    """The same evaluation without ROS: :func:`robossm_ros.eval.rollout.run_episode` per init state."""
    cfg = replace(cfg, gamma=resolve_gamma(cfg))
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
        "how": how, "config": asdict(cfg) | render_record(cfg.render_detail), "task": task, "prompt": bags,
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
def run_from_configs(cfg: OverRosConfig, output: OverRosOutput) -> int:
    """Run ``robossm eval --over-ros``; prints the results JSON; returns an exit code."""
    if cfg.episodes_jsonl is None and output.out:
        cfg = replace(cfg, episodes_jsonl=str(Path(output.out).with_suffix(".episodes.jsonl")))

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    def on_sigterm(signum, frame):  # stop like Ctrl-C: the launcher then stops both nodes cleanly
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_sigterm)
    try:
        result = run_over_ros(cfg, progress)
        if output.compare_in_process:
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
    if output.out:
        Path(output.out).parent.mkdir(parents=True, exist_ok=True)
        Path(output.out).write_text(text + "\n")
    if output.compare_in_process and result["differences"]:
        print("error: over-ROS outcomes differ from in-process:\n  " + "\n  ".join(result["differences"]),
              file=sys.stderr)
        return 1
    return 0


WAY = Way("--over-ros", "the same episodes through sim_bridge_node + policy_node over DDS (the ROS-side harness)",
          (OverRosConfig, OverRosOutput), run_from_configs, errors="error")
