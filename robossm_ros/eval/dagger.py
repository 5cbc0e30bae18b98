"""DAgger rounds: the policy drives, the scripted expert says at every visited state what it would do.

A policy trained on demonstrations only ever saw the expert's states; in closed loop it drifts into states
the demonstrations never showed (a hand 2 cm beside the object, open, waiting) and has no label for them.
A DAgger round (Ross et al., 2011) rolls the current policy out in training scenes and records, at every
state it visits, the expert's action there: the experts are feedback controllers on privileged state
(:mod:`robossm_ros.sim.experts`), so their action is defined off the demonstrated path too ("go to the
grasp point", "close now"). The bags these rollouts make are training *queries* only, never prompts: the
prompt must show the task done (:attr:`robossm_ros.train.cache.CachedEpisode.prompt`).

    robossm dagger --checkpoint runs/R/last --bags DEMOS --suite libero_object_ambiguous --per-task 2 \\
        --out $ROBOSSM_DATA/dagger/r1 --workers 2

Per rollout (a task, a sampled scene): the policy is prefilled with ``prompt_demos`` of the task's bags under
``--bags`` (drawn per rollout), an expert is started on the same scene, and each step the simulator executes
the policy's action (or, with probability ``beta``, the expert's: the classic mixture; or, during a
``--freeze``, none: the arm held still, the hand open), through the episode
runner evaluation uses (:class:`robossm_ros.sim.episode_runner.EpisodeRunner`). The bag records the
observations and the expert's labels; its metadata (``generation["dagger"]``) names the checkpoint digest,
the prompt, beta and the outcome. A rollout ends at LIBERO's success, the step limit, or when the expert
gives up (its labels would mean nothing after). Scenes are the task's sampled scenes from
:data:`DAGGER_SCENE_BASE` (never a LIBERO init state, never a demonstration's scene); reruns resume.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from robossm_ros.config import add_options, build, check_fields, option
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.policy_io import clip_action, policy_obs
from robossm_ros.eval.runner import bags_by_task, close_worker_envs, worker_env, worker_policy
from robossm_ros.models.checkpoint import checkpoint_digest, checkpoint_image_size, resolve_checkpoint
from robossm_ros.models.conditioning import prompt_state
from robossm_ros.sim import suites as _suites
from robossm_ros.sim.demos import StepRecorder, attempt_rng, clean_stale_temporaries, demo_path, existing_demos
from robossm_ros.sim.episode_runner import EpisodeRunner
from robossm_ros.sim.libero_env import SAMPLED_SCENE_BASE
from robossm_ros.sim.render_detail import render_detail_option
from robossm_ros.workers import die_with_parent

DAGGER_SCENE_BASE = SAMPLED_SCENE_BASE + 500
"""First scene index of the rollouts: sampled scenes past any demonstration's (1000 + a few dozen)."""
FREEZE_START = (10, 45)
"""Where a ``--freeze`` may start (steps, inclusive): during the approach, before the demonstrations' usual close."""


@dataclass
class DaggerConfig:
    """``robossm dagger`` settings."""

    checkpoint: str = option(help="the policy that drives (checkpoint directory or pretrained:NAME)")
    bags: Path = option(help="the training tasks' demonstration bags: each rollout's prompt is drawn from its "
                             "task's bags here")
    suite: str = option(help="project suite (see `robossm demos suites`)")
    out: Path = option(help="where the rollouts' bags go: OUT/<suite>/<task>/demo_<scene>")
    per_task: int = option(2, range=(1, None), help="rollouts wanted per task (existing ones count)")
    tasks: list[str] | None = option(None, help="subset of the suite's task names (default: all of --split)")
    split: str = option("train", choices=_suites.SPLITS, help="which of the suite's tasks")
    prompt_demos: int = option(2, range=(1, 64), help="demonstrations in each rollout's prompt")
    beta: float = option(0.0, range=(0.0, 1.0),
                         help="probability, per step, that the simulator executes the expert's action instead "
                              "of the policy's (0: the policy drives throughout)")
    freeze: int = option(0, range=(0, 200), metavar="STEPS",
                         help="once per rollout, hold the arm still with the hand open for 5..STEPS steps, from a "
                              f"random step in {list(FREEZE_START)}: the expert's labels keep saying where to go, so "
                              "the close is learnt from where the hand is, not from the step count (0: off)")
    seed: int = option(0, help="randomness of the prompt draw, the expert, the freeze and the mixture (per "
                               "rollout: seed, task, scene)")
    workers: int = option(1, range=(1, None), help="simulator processes (one env and policy each)")
    threads: int = option(1, range=(1, None), help="torch threads per worker")
    max_steps: int | None = option(None, range=(1, None), help="rollout length limit (default: the suite's)")
    render_detail: str = render_detail_option("in each bag")

    def __post_init__(self):
        suite = _suites.get_suite(self.suite)
        check_fields(self)
        if not self.tasks:
            self.tasks = suite.tasks(self.split)
        unknown = [t for t in self.tasks if t not in suite.tasks("all")]
        if unknown:
            raise ValueError(f"--tasks: not in suite {self.suite!r}: {unknown}")
        self.checkpoint = str(resolve_checkpoint(self.checkpoint))
        self.out = Path(self.out)


def rollout(cfg: DaggerConfig, task: str, scene: int, prompt_bags: list[str]) -> dict:
    """One rollout of ``cfg.checkpoint`` on ``task`` from ``scene``, labelled by the expert; writes its bag.

    Returns:
        {"task", "scene", "steps", "success", "expert_gave_up", "executed_expert", "seconds", "bag"}.
    """
    from robossm_ros.sim.experts import expert_for  # deferred: the experts import mujoco
    from robossm_ros.sim.experts.base import GRIPPER_OPEN  # deferred: as above

    t0 = time.perf_counter()
    image_size = checkpoint_image_size(cfg.checkpoint)
    policy = worker_policy(cfg.checkpoint, "cpu")
    env = worker_env(cfg.suite, task, image_size, cfg.max_steps, cfg.render_detail)
    state = prompt_state(policy, [read_episode(b) for b in prompt_bags])
    rng = attempt_rng(cfg.seed, task, scene, stream="dagger")
    frozen = range(0)
    if cfg.freeze:
        start = int(rng.integers(FREEZE_START[0], FREEZE_START[1] + 1))
        frozen = range(start, start + int(rng.integers(min(5, cfg.freeze), cfg.freeze + 1)))
    hold = np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], float)
    expert = expert_for(env)(env, attempt_rng(cfg.seed, task, scene))
    episode = EpisodeRunner(env, cfg.suite)
    obs = episode.start(scene)
    recorder = StepRecorder(env)
    labels, from_expert = [], 0
    while episode.active:
        label = expert.act(obs)
        if expert.done:  # gave up: no label for this state or any later one
            break
        recorder.add(obs)
        labels.append(label)
        action, state = policy.step(policy_obs(obs), state)
        if episode.steps in frozen:
            action = hold
        elif cfg.beta and rng.random() < cfg.beta:
            action, from_expert = label, from_expert + 1
        obs, _ = episode.step(clip_action(action))
    outcome = {"task": task, "scene": int(scene), "steps": len(labels), "success": bool(episode.success),
               "expert_gave_up": bool(expert.done), "executed_expert": from_expert,
               "frozen": [frozen.start, frozen.stop] if len(frozen) else []}
    if labels:
        generation = {"dagger": {"checkpoint_sha256": checkpoint_digest(cfg.checkpoint)[:16],
                                 "checkpoint": cfg.checkpoint, "prompt_bags": [Path(b).name for b in prompt_bags],
                                 "beta": cfg.beta, "seed": cfg.seed, **{k: outcome[k] for k in (
                                     "success", "expert_gave_up", "executed_expert", "frozen")}}}
        ep = recorder.episode(np.stack(labels), cfg.suite, scene, success=episode.success, generation=generation)
        path = demo_path(cfg.out, cfg.suite, task, scene)
        try:
            write_episode(path, ep)
        except FileExistsError:  # a concurrent run wrote it (bags are atomic): keep that one
            pass
        outcome["bag"] = str(path)
    outcome["seconds"] = round(time.perf_counter() - t0, 1)
    return outcome


def _init(threads: int, parent: int) -> None:
    torch.set_num_threads(threads)
    die_with_parent(parent)


def _job(args) -> dict:
    return rollout(*args)


def plan(cfg: DaggerConfig) -> list[tuple[DaggerConfig, str, int, list[str]]]:
    """The rollouts still to run: ``(cfg, task, scene, prompt bags)``, ``per_task`` scenes per task from
    :data:`DAGGER_SCENE_BASE` on, those whose bag exists left out (resume).

    Raises:
        ValueError: a task has fewer than ``prompt_demos`` bags under ``cfg.bags``.
    """
    index = bags_by_task(cfg.bags)
    jobs = []
    for task in cfg.tasks:
        pool = [str(b) for b in index.get(task, ([], {}))[0]]
        if len(pool) < cfg.prompt_demos:
            raise ValueError(f"--bags {cfg.bags}: task {task!r} has {len(pool)} bag(s), the prompt needs "
                             f"{cfg.prompt_demos}")
        have = existing_demos(cfg.out, cfg.suite, task)
        for k in range(cfg.per_task):
            scene = DAGGER_SCENE_BASE + k
            if scene in have:
                continue
            rng = attempt_rng(cfg.seed, task, scene, stream="prompt")
            prompt = [pool[i] for i in sorted(rng.choice(len(pool), size=cfg.prompt_demos, replace=False))]
            jobs.append((cfg, task, scene, prompt))
    return jobs


def run(cfg: DaggerConfig, quiet: bool = False) -> list[dict]:
    """Run every planned rollout (workers > 1: a spawn pool, one simulator and policy per process), after
    removing what a killed run left half-written."""
    clean_stale_temporaries(cfg.out, cfg.suite, list(cfg.tasks))
    jobs = plan(cfg)
    out = []

    def report(r: dict) -> None:
        out.append(r)
        if not quiet:
            print(f"[dagger] {len(out)}/{len(jobs)} {r['task']} scene {r['scene']}: {r['steps']} steps, "
                  f"success {r['success']}{', expert gave up' if r['expert_gave_up'] else ''} "
                  f"({r['seconds']} s)", flush=True)

    if cfg.workers <= 1 or len(jobs) <= 1:
        torch.set_num_threads(cfg.threads)
        try:
            for j in jobs:
                report(rollout(*j))
        finally:
            close_worker_envs()
        return out
    os.environ.setdefault("MUJOCO_GL", "egl")
    with mp.get_context("spawn").Pool(cfg.workers, initializer=_init, initargs=(cfg.threads, os.getpid())) as pool:
        for r in pool.imap_unordered(_job, jobs):
            report(r)
    return out


def register(parser: argparse.ArgumentParser) -> None:
    """The ``robossm dagger`` options (robossm_ros/cli.py)."""
    add_options(parser, DaggerConfig)
    parser.set_defaults(func=_main)


def _main(args) -> int:
    try:
        cfg = build(DaggerConfig, args)
        t0 = time.perf_counter()
        rows = run(cfg)
    except (KeyError, ValueError) as exc:
        print(f"robossm dagger: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    n = len(rows)
    print(f"{n} rollout(s) in {wall:.0f} s, {sum(r['success'] for r in rows)} succeeded, "
          f"{sum(r['steps'] for r in rows)} labelled steps, under {cfg.out / cfg.suite}")
    return 0
