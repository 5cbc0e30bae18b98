"""The prompt swap: is the prompt what decides which object a policy takes?

In ``libero_object_ambiguous`` four to six tasks share each training scene (the same objects, the
same 50 LIBERO init states) and differ only in the goal (:mod:`robossm_ros.sim.scene_tasks`). The
swap runs one task's env from a scene twice: once prompted with that task's own training
demonstrations (*right*) and once with those of another task of the same scene (*wrong*). Success
is always LIBERO's check of the env's (the right) task; only the prompt differs. A policy that reads
its prompt succeeds with the right prompt and fails, going for the other object, with the wrong one;
one that ignores the prompt does the same in both.

- **Pairs.** The wrong task of an evaluated task is the next evaluated task of its scene (cyclic, in
  the suite's order); a task evaluated alone in its scene takes the next task of its scene in the
  suite. ``tasks_per_scene=2`` therefore gives one mutual pair per scene (the scene's own task and
  its first scene task, each with the other's prompt).
- **Init states.** Episodes start from init states that no demonstration of *any* task of the scene
  under the bag root came from (the scene's tasks share init states): by default those above the
  highest one used, or those of an explicit range (e.g. 40-49) less any used. Right and wrong run
  the same init states (they depend on task and seed only).
- **Prompts.** Both prompts are training demonstrations of their task, from the same init states
  where the two tasks share enough (so the two prompts show the very same scenes and differ only in
  the object taken), otherwise drawn independently.
"""
from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from robossm_ros.eval.protocol import Point, _seed, select_prompt
from robossm_ros.eval.runner import bags_by_task
from robossm_ros.sim.libero_env import LiberoEnv
from robossm_ros.sim.scene_tasks import parse_scene_task, scene_task_name, target_of

RIGHT, WRONG = "right", "wrong"


def scene_of(task: str) -> str:
    """The task naming the scene ``task`` starts from: a scene task's base (whose init states it uses),
    in a layout k >= 1 the base's own item in that layout (a layout is a scene of its own), else itself."""
    derived = parse_scene_task(task)
    if derived is None:
        return task
    if derived.layout:
        return scene_task_name(derived.base_task, target_of(derived.base_task)[:-2], derived.layout)
    return derived.base_task


def scene_groups(tasks: list[str]) -> dict[str, list[str]]:
    """Tasks by scene, each scene's tasks (and the scenes) in the order given."""
    groups: dict[str, list[str]] = defaultdict(list)
    for t in tasks:
        if t not in groups[scene_of(t)]:
            groups[scene_of(t)].append(t)
    return dict(groups)


def per_scene(tasks: list[str], k: int) -> list[str]:
    """The first ``k`` tasks of each scene (all for ``k`` <= 0), in the order given."""
    if k <= 0:
        return list(tasks)
    keep = {t for group in scene_groups(tasks).values() for t in group[:k]}
    return [t for t in tasks if t in keep]


def swap_pairs(tasks: list[str], scene_tasks: list[str]) -> list[tuple[str, str]]:
    """``(task, wrong task)`` for every evaluated task (see the module docstring for the rule).

    Args:
        tasks: the evaluated tasks.
        scene_tasks: every task the wrong prompt may come from (the suite's training tasks).

    Raises:
        ValueError: a task whose scene has no other task.
    """
    evaluated = scene_groups(tasks)
    every = scene_groups(list(scene_tasks) + [t for t in tasks if t not in scene_tasks])
    pairs = []
    for t in dict.fromkeys(tasks):
        scene = scene_of(t)
        group = evaluated[scene] if len(evaluated[scene]) > 1 else every[scene]
        if len(group) < 2:
            raise ValueError(f"task {t!r}: no other task of its scene ({scene}) to take the wrong prompt "
                             f"from (the prompt swap needs a suite with several tasks per scene, e.g. "
                             f"libero_object_ambiguous)")
        pairs.append((t, group[(group.index(t) + 1) % len(group)]))
    return pairs


def swap_points(checkpoints: list[tuple[str, str]], suite: str, pairs: list[tuple[str, str]],
                prompt_demos: list[int], dilations=(1,), gammas=(1.0,), seeds=(0,)) -> list[Point]:
    """Two points per (checkpoint, pair, N, alpha, gamma, seed): labels ``<label>_right`` (the task's
    own prompt) and ``<label>_wrong`` (the pair's other task's prompt), in the env of the task."""
    points = []
    for label, ckpt in checkpoints:
        for task, wrong in pairs:
            for n in prompt_demos:
                for a in dilations:
                    for g in gammas:
                        for seed in seeds:
                            for which, pt in ((RIGHT, task), (WRONG, wrong)):
                                points.append(Point(f"{label}_{which}", ckpt, suite, task, n, a, g, seed,
                                                    prompt_task=pt))
    return points


def scene_used_inits(index: dict[str, tuple[list[Path], dict[Path, int]]], scene: str) -> set[int]:
    """Init states any bag of any task of ``scene`` came from (``index``: runner.bags_by_task)."""
    return {i for task, (_, init_of) in index.items() if scene_of(task) == scene
            for i in init_of.values() if i >= 0}


def free_init_states(n_init: int, used: set[int], init_range: list[int] | None = None) -> list[int]:
    """Init states no training demo of the scene came from: ``init_range`` less ``used``, or (no range)
    every one above the highest used."""
    if init_range:
        return sorted({i for i in init_range if 0 <= i < n_init and i not in used})
    start = max(used) + 1 if used else 0
    return list(range(start, n_init))


def _n_init_states(suite: str, task: str) -> int:
    return LiberoEnv(suite, task, cameras=False).n_init_states  # builds no simulator


def swap_prompt(point: Point, index: dict, partner: str | None) -> list[Path]:
    """The prompt bags of a swap point: N demonstrations of its prompt task.

    The N init states are drawn (seeded by task, seed, N) from those both the task and its
    ``partner`` (the other task of the pair) have demonstrations of, so the right and the wrong prompt
    show the same scenes; where they share fewer than N, each prompt is drawn on its own.

    Raises:
        ValueError: the prompt task has fewer than N bags.
    """
    n, task, pt = point.prompt_demos, point.task, point.prompt_task or point.task
    if n == 0:
        return []
    pool, init_of = index.get(pt, ([], {}))
    inits = [set(v for v in index.get(t, ([], {}))[1].values() if v >= 0) for t in {task, partner or task}]
    common = sorted(set.intersection(*inits) & set(init_of.values()))
    if len(common) >= n:
        rng = np.random.default_rng(_seed(task, point.seed, n, "swap-prompt"))
        chosen = sorted(common[i] for i in rng.choice(len(common), size=n, replace=False))
        by_init: dict[int, Path] = {}
        for bag in pool:  # sorted: the first bag of an init state
            by_init.setdefault(init_of[bag], bag)
        return [by_init[i] for i in chosen]
    return select_prompt(pool, init_of, replace(point, task=pt, prompt_task=""))


def plan_swap(points: list[Point], bag_root: str | Path | dict, episodes: int, init_range: list[int] | None = None,
              n_init_states: Callable[[str, str], int] | None = None) -> list[tuple[Point, int, int, list[str]]]:
    """The prompt swap's episodes: ``(point, episode, init state, prompt bags)``.

    Args:
        points: swap points (:func:`swap_points`).
        bag_root: the training bags (every task of the evaluated scenes), or an index of them
            (:func:`robossm_ros.eval.runner.bags_by_task`).
        episodes: per point.
        init_range: the init states to start from (less those training demos used); default those
            above the highest used in the scene.
        n_init_states: ``(suite, task) -> number of LIBERO init states`` (default: LIBERO's).

    Raises:
        ValueError: a prompt task of another scene, too few bags for a prompt, or too few free
            init states.
    """
    index = bag_root if isinstance(bag_root, dict) else bags_by_task(bag_root)
    n_init_states = n_init_states or _n_init_states
    partner = {p.task: p.prompt_task for p in points if p.prompt_task and p.prompt_task != p.task}
    jobs = []
    for point in points:
        pt = point.prompt_task or point.task
        scene = scene_of(point.task)
        if scene_of(pt) != scene:
            raise ValueError(f"prompt swap: {point.task!r} would be prompted with {pt!r}, a task of another "
                             f"scene ({scene_of(pt)})")
        if len(index.get(pt, ([], {}))[0]) < point.prompt_demos:
            raise ValueError(f"task {pt!r}: {len(index.get(pt, ([], {}))[0])} demonstration bags available, "
                             f"prompt_demos={point.prompt_demos} needs that many (the prompt swap's prompts are "
                             f"training demonstrations: --bags is the training bag root)")
        prompt = swap_prompt(point, index, partner.get(point.task))
        used = scene_used_inits(index, scene)
        free = free_init_states(n_init_states(point.suite, point.task), used, init_range)
        if len(free) < episodes:
            where = f"in {min(init_range)}-{max(init_range)}" if init_range else \
                f"above {max(used) if used else -1}, the highest a demonstration of the scene used,"
            raise ValueError(f"task {point.task!r}: {len(free)} init states {where} are free of the scene's "
                             f"training demonstrations; {episodes} episodes requested (choose --init-states)")
        rng = np.random.default_rng(_seed(point.task, point.seed, "init"))
        inits = [free[i] for i in rng.permutation(len(free))[:episodes]]
        jobs += [(point, e, init, [str(p) for p in prompt]) for e, init in enumerate(inits)]
    return jobs


def parse_ranges(text: str) -> list[int]:
    """``"40-49"``, ``"30-34,40,45-46"`` -> the listed integers, ascending.

    Raises:
        ValueError: not of that form, or a range going down.
    """
    out: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(f"{text!r}: expected init states like 40-49 or 30-34,40")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        if b < a:
            raise ValueError(f"{text!r}: the range {part} goes down")
        out.update(range(a, b + 1))
    return sorted(out)
