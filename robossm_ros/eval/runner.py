"""Run evaluation points in worker processes (one simulator per process), resumably.

Each job is one episode. A worker keeps its simulator (per task), its policies (per checkpoint) and
its prefilled prompt states (per point) between jobs, so a point costs one prefill per worker. The
parent appends every finished episode to the results file at once: an interrupted evaluation resumes
from its last finished episode.
"""
from __future__ import annotations

import functools
import multiprocessing as mp
import os
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from robossm_ros.data.bag_discovery import bag_task, find_bags
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.eval.latent import trajectory_features, tsne_plot
from robossm_ros.eval.protocol import Point, ResultsFile, select_init_states, select_prompt
from robossm_ros.eval.rollout import run_episode
from robossm_ros.eval.video import write_video
from robossm_ros.models.checkpoint import checkpoint_digest, checkpoint_image_size, load_policy
from robossm_ros.sim.libero_env import LiberoEnv
from robossm_ros.sim.render_detail import RENDER_DETAIL, check_render_detail, render_record
from robossm_ros.sim.scene_tasks import parse_scene_task, target_of
from robossm_ros.workers import die_with_parent
from robossm_ros.models.conditioning import prompt_state, task_language

_W: dict = {}  # per-worker caches
ROUND = 5  # episodes per point per round of the job order (see evaluate)


def bags_by_task(bag_root: str | Path) -> dict[str, tuple[list[Path], dict[Path, int]]]:
    """Every demonstration bag under ``bag_root`` by task (:func:`robossm_ros.data.bag_discovery.bag_task`):
    the task's bags (sorted) and the init state each came from (-1 when unknown). One pass over the bags;
    a bag that is no demonstration (``EpisodeInfo.demonstration``: a DAgger rollout) is never a prompt."""
    out: dict[str, tuple[list[Path], dict[Path, int]]] = {}
    for bag in find_bags(bag_root):
        info = summarize_bag(bag).info
        if info is not None and not info.demonstration:
            continue
        name = bag_task(bag, info)
        pool, init_of = out.setdefault(name, ([], {}))
        pool.append(bag)
        init_of[bag] = info.init_state_index if info else -1
    return out


def task_bags(bag_root: str | Path, task: str) -> tuple[list[Path], dict[Path, int]]:
    """The bags of one task under ``bag_root`` (sorted) and the init state each came from."""
    return bags_by_task(bag_root).get(task, ([], {}))


def in_rounds(jobs: list[tuple], points: list[Point], round_size: int | None = None) -> list[tuple]:
    """Jobs ``(point, episode, ...)`` in rounds of ``round_size`` (default ROUND) episodes: every point
    gets its first episodes of a round before any point gets later ones, so an evaluation stopped
    part-way leaves comparable points (not one model finished and the other unstarted). Within a round,
    jobs stay grouped by task, so a worker rarely switches simulator."""
    size = round_size or ROUND
    order = {pt: k for k, pt in enumerate(dict.fromkeys(points))}
    return sorted(jobs, key=lambda j: (j[1] // size, j[0].task, order[j[0]], j[1]))


@functools.lru_cache(maxsize=4096)
def _init_of_bag(path: str) -> int:
    info = summarize_bag(path).info
    return int(info.init_state_index) if info else -1


def worker_policy(checkpoint: str, device: str):
    """This worker process's policy of ``checkpoint`` (loaded once)."""
    key = ("policy", checkpoint)
    if key not in _W:
        _W[key] = load_policy(checkpoint, device=device)
    return _W[key]


def worker_env(suite: str, task: str, image_size: int, max_steps: int | None, render_detail: str):
    """This worker process's simulator for ``task`` (one at a time: memory)."""
    key = ("env", suite, task, image_size, max_steps, render_detail)
    if key not in _W:
        close_worker_envs()
        _W[key] = LiberoEnv(suite, task, image_size=image_size, cameras=True, max_steps=max_steps,
                            render_detail=render_detail)
    return _W[key]


def close_worker_envs() -> None:
    """Free this process's simulator now (an in-process run's end), not in an interpreter-exit destructor."""
    for key in [k for k in _W if k[0] == "env"]:
        _W.pop(key).close()


def _prompt_state(point: Point, prompt_bags: list[str], device: str):
    key = ("prompt", point.key())
    if key not in _W:
        policy = worker_policy(point.checkpoint, device)
        episodes = [read_episode(b) for b in prompt_bags] if policy.config.use_prompts else []
        _W[key] = prompt_state(policy, episodes, _language(policy, point), gamma=point.prompt_gamma,
                               time_dilation=point.dilation)
    return _W[key]


def _language(policy, point: Point):
    """The `w/ lang` and MTL variants are conditioned on the prompt task's instruction."""
    return task_language(policy, language_of(point.suite, point.prompt_task or point.task))


def language_of(suite: str, task: str) -> str:
    return LiberoEnv(suite, task, cameras=False).language  # builds no simulator


def _init_worker(threads: int, parent_pid: int | None = None) -> None:
    torch.set_num_threads(threads)
    if parent_pid is not None:  # a pool worker: end with the evaluation that started it
        die_with_parent(parent_pid)


def _job(args) -> tuple[int, dict]:
    job_id, point, episode, init_state, prompt_bags, image_size, max_steps, render_detail, device, partial, media = args
    policy = worker_policy(point.checkpoint, device)
    env = worker_env(point.suite, point.task, image_size, max_steps, render_detail)
    state = _prompt_state(point, prompt_bags, device)
    frames = [] if media.get("video") else None
    trace = [] if media.get("tsne") else None
    outcome = run_episode(env, policy, state, init_state, gamma=point.gamma, partial_credit=partial,
                          frames=frames, trace=trace)
    stem = f"{point.model}_{_task_stem(point.task)}_n{point.prompt_demos}_a{point.dilation}_g{point.gamma}{f'_pg{point.prefill_gamma:g}' if point.prefill_gamma else ''}_s{point.seed}_e{episode}"
    if frames:
        outcome["video"] = str(write_video(Path(media["dir"]) / "videos" / f"{stem}.gif", frames))
    if trace:
        outcome["tsne"] = str(_tsne(policy, point, prompt_bags, trace, Path(media["dir"]) / "tsne" / f"{stem}.png"))
    return job_id, outcome


def _task_stem(task: str) -> str:
    """A file-name stem of a task: its first 40 characters, or for a scene task (whose first 40
    characters several tasks share) the scene, its layout if not the shipped one, and the item, e.g.
    ``KETCHUP_milk``, ``KETCHUP_L2_milk``."""
    derived = parse_scene_task(task)
    if derived is None:
        return task[:40]
    scene = derived.base_task[len("pick_up_the_"):-len("_and_place_it_in_the_basket")]
    layout = f"_L{derived.layout}" if derived.layout else ""
    return f"{scene.upper()}{layout}_{derived.target.removesuffix('_1')}"


def _tsne(policy, point: Point, prompt_bags: list[str], trace: list[dict], path: Path) -> Path:
    prompt = [read_episode(b) for b in prompt_bags] if policy.config.use_prompts else []
    rollout = {k: np.stack([o[k] for o in trace]) for k in ("agentview", "wrist", "proprio")}
    feats, seg = trajectory_features(policy, prompt, rollout, _language(policy, point))
    return tsne_plot(feats, seg, path, f"{point.model}: {point.task} (N_test={point.prompt_demos})")


def plan_jobs(points: list[Point], bag_root: str | Path, episodes: int) -> list[tuple[Point, int, int, list[str]]]:
    """The episodes of the test-task protocol: ``(point, episode, init state, prompt bags)`` for each
    point's ``episodes`` episodes (see :mod:`robossm_ros.eval.protocol`)."""
    index = bags_by_task(bag_root)
    jobs = []
    for point in points:
        pool, init_of = index.get(point.task, ([], {}))
        prompt = select_prompt(pool, init_of, point)
        n_init = LiberoEnv(point.suite, point.task, cameras=False).n_init_states  # builds no simulator
        inits = select_init_states(n_init, set(init_of.values()) - {-1}, episodes, point)
        jobs += [(point, e, init, [str(p) for p in prompt]) for e, init in enumerate(inits)]
    return jobs


def evaluate(points: list[Point], bag_root: str | Path, results: str | Path, episodes: int = 20,
             workers: int = 1, threads: int | None = None, device: str = "cpu", max_steps: int | None = None,
             partial_credit: bool = False, quiet: bool = False, videos: int = 0, tsne: int = 0,
             plan: list[tuple[Point, int, int, list[str]]] | None = None,
             render_detail: str = RENDER_DETAIL) -> ResultsFile:
    """Evaluate every point for ``episodes`` episodes; skip episodes already in ``results``.

    Args:
        points: what to evaluate.
        bag_root: directory holding the test tasks' demonstration bags (the prompt pool).
        results: JSON-lines results file (appended).
        plan: the episodes, ``(point, episode, init state, prompt bags)``, when another protocol chose
            them (the prompt swap: :func:`robossm_ros.eval.swap.plan_swap`); default
            :func:`plan_jobs` (``bag_root``, ``episodes``).
        workers: simulator processes (2 on this machine roughly halves the time).
        threads: torch threads per process; default the cores shared out over the workers.
        max_steps: episode limit; default the suite's.
        partial_credit: LIBERO-Long scoring (fraction of goal predicates).
        videos, tsne: for the first this-many episodes of each point, write an agentview GIF /
            a latent t-SNE plot (prompt vs. rollout) next to the results file.
        render_detail: what the cameras draw (:mod:`robossm_ros.sim.render_detail`); every episode's
            record names it.

    Returns:
        the results file with every episode of every point.
    """
    if threads is not None and threads < 1:
        raise ValueError(f"--threads must be at least 1, got {threads}")
    check_render_detail(render_detail, "--render-detail")
    res = ResultsFile(results)
    if plan is None:
        plan = plan_jobs(points, bag_root, episodes)
    sizes: dict[str, int] = {}
    jobs = []
    for point, e, init, prompt in plan:
        if point.checkpoint not in sizes:
            sizes[point.checkpoint] = checkpoint_image_size(point.checkpoint)
        if not res.has(point, e):
            jobs.append((point, e, init, list(prompt), sizes[point.checkpoint]))
    if not jobs:
        return res
    jobs = in_rounds(jobs, points)
    ctx = mp.get_context("spawn")
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // max(1, workers))
    media_dir = str(Path(results).parent)
    payload = [(j, p, e, i, pr, s, max_steps, render_detail, device, partial_credit,
                {"video": e < videos, "tsne": e < tsne, "dir": media_dir})
               for j, (p, e, i, pr, s) in enumerate(jobs)]
    bar = tqdm(total=len(payload), desc="eval episodes", unit="ep", disable=quiet)
    ckpt_hash = {}

    def record(job_id: int, outcome: dict) -> None:
        point, e, _, prompt, _ = jobs[job_id]
        if point.checkpoint not in ckpt_hash:
            ckpt_hash[point.checkpoint] = checkpoint_digest(point.checkpoint)[:16]
        extra = {"checkpoint_sha256": ckpt_hash[point.checkpoint], "prompt_bags": [Path(p).name for p in prompt],
                 **render_record(render_detail)}
        if point.prompt_task:  # a prompt swap: whose demonstrations the prompt was, and that task's object
            extra.update(prompt="right" if point.prompt_task == point.task else "wrong",
                         prompt_target=target_of(point.prompt_task),
                         prompt_inits=[_init_of_bag(p) for p in prompt])
        res.append(point, e, outcome, extra)
        bar.update(1)
        bar.set_postfix(success=f"{np.mean([r['success'] for r in res.rows]):.2f}")

    if workers <= 1:
        _init_worker(threads)
        try:
            for args in payload:
                record(*_job(args))
        finally:
            close_worker_envs()
            _W.clear()
    else:
        with ctx.Pool(workers, initializer=_init_worker, initargs=(threads, os.getpid())) as pool:
            for job_id, outcome in pool.imap_unordered(_job, payload):
                record(job_id, outcome)
    bar.close()
    return res
