"""`robossm eval --offline`: in-context imitation measured on recorded demonstrations, no simulator.

For each test task and prompt size N, a held-out demonstration of the task (the *query*) is scored by
the L1 error, in normalised action units (the training loss's units), of the actions the policy
predicts along it after a prompt of N other demonstrations of the same task. As a control the same
query is scored after N demonstrations of a *different* test task: a policy that learns from its
prompt predicts the query better after the right task's demonstrations. It takes minutes where the
simulator sweep takes hours, and it separates "does the prompt inform the actions" from closed-loop
success. Queries are left out of their own prompts (leave-one-out), so N is at most the pool size - 1.

    robossm eval --offline --checkpoint robossm=CKPT --checkpoint icrt=CKPT --bags DIR \\
        --prompt-demos 1,2,4,8,16,31 --queries 4 --out results/libero_object_offline

``--other-prompt scene`` asks the same question inside the training scenes of a suite with several
tasks per scene (``libero_object_ambiguous``): the control prompt is N demonstrations of *another task
of the query's scene* (the next one of its scene, as in the prompt swap, robossm_ros/eval/swap.py),
so the two prompts start from the same kind of scene and differ only in the object taken. Where the two
tasks have demonstrations from enough common init states, both prompts are drawn from the same init
states (never the query's own): the very same scenes, another target. Queries should be demos the
checkpoint was not trained on: ``--query-init-states 12-19`` picks them among the bags from those
init states (e.g. demos generated after training on init states 0-11).

    robossm eval --offline --other-prompt scene --suite libero_object_ambiguous --checkpoint robossm=CKPT \\
        --bags TRAINING_BAGS --query-init-states 12-19 --prompt-demos 1,2,4 --queries 2
"""
from __future__ import annotations

import csv
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from robossm_ros.data.bag_read import read_episode
from robossm_ros.eval.protocol import _seed
from robossm_ros.models.conditioning import prompt_state
from robossm_ros.eval.runner import bags_by_task
from robossm_ros.eval.swap import scene_groups, scene_of, swap_pairs
from robossm_ros.models.checkpoint import checkpoint_digest, load_policy


def query_l1(policy, prompt: list, query) -> float:
    """Mean |predicted - recorded| action of ``query`` after ``prompt``, in normalised action units."""
    state = prompt_state(policy, prompt)
    pred = torch.from_numpy(policy.predict_actions(query, state))
    target = torch.from_numpy(np.asarray(query.actions, np.float64))
    norm = policy.normalizer
    return float((norm.actions(pred) - norm.actions(target)).abs().mean())


def draw(pool: list[Path], n: int, exclude: Path | None, *key) -> list[Path]:
    """``n`` bags of ``pool`` other than ``exclude``, drawn with a seed made of ``key`` (sorted order)."""
    cands = [p for p in pool if p != exclude]
    if n > len(cands):
        raise ValueError(f"{key[0]!r}: {len(cands)} bags available besides the query, prompt_demos={n} needs "
                         f"that many (prompt_demos is at most the pool size - 1)")
    rng = np.random.default_rng(_seed(*key))
    return [cands[i] for i in sorted(rng.choice(len(cands), size=n, replace=False))]


def draw_paired(index: dict, task: str, other: str, n: int, query: Path, *key) -> tuple[list[Path], list[Path]]:
    """N bags of ``task`` and N of ``other`` for ``query`` (a bag of ``task``): from the same N init
    states (common to both, never the query's) where there are enough, else each drawn on its own
    (still leaving out the query and every bag of its init state). ``index``: runner.bags_by_task.

    Raises:
        ValueError: a task has fewer than N bags besides the query's init state.
    """
    q_init = index[task][1].get(query, -1)
    pools = {t: [b for b in index[t][0] if b != query and (q_init < 0 or index[t][1][b] != q_init)]
             for t in (task, other)}
    inits = {t: {index[t][1][b]: b for b in reversed(pools[t]) if index[t][1][b] >= 0} for t in (task, other)}
    common = sorted(set(inits[task]) & set(inits[other]))
    if len(common) >= n:
        rng = np.random.default_rng(_seed(*key, "paired"))
        chosen = sorted(common[i] for i in rng.choice(len(common), size=n, replace=False))
        return [inits[task][i] for i in chosen], [inits[other][i] for i in chosen]
    return (draw(pools[task], n, None, task, *key[1:]), draw(pools[other], n, None, other, *key[1:]))


def offline_sweep(checkpoints: list[tuple[str, str]], bag_root: str | Path, tasks: list[str],
                  prompt_demos: list[int], queries: int, seed: int = 0, quiet: bool = False,
                  other_prompt: str = "task", query_inits: list[int] | None = None,
                  skip_missing: bool = False) -> list[dict]:
    """One row per (model, query task, prompt task, N, query bag): {"l1", ...}.

    Args:
        other_prompt: ``"task"``: the control prompt is the next task of ``tasks`` (the unseen-task
            comparison); ``"scene"``: the next task of the query's scene among ``tasks`` (rows then
            also name ``other_task`` and the query's init state).
        query_inits: draw the queries among the bags from these init states only (held-out demos).
        skip_missing: ``"scene"`` mode: leave out (with a note) tasks without bags or without another
            task of their scene, instead of failing.

    Raises:
        ValueError: a task with no bags, fewer than ``queries`` + N bags, or fewer than two tasks.
    """
    if other_prompt not in ("task", "scene"):
        raise ValueError(f"other_prompt must be 'task' or 'scene', got {other_prompt!r}")
    index = bags_by_task(bag_root)
    scene_mode = other_prompt == "scene"
    if scene_mode:
        if skip_missing:  # too few (held-out) bags to draw the queries from counts as missing
            index_q = {t: v for t, v in index.items() if sum(
                query_inits is None or i in set(query_inits) for i in v[1].values()) >= queries}
        tasks, partner = _scene_partners(tasks, index_q if skip_missing else index, skip_missing, quiet)
    elif len(tasks) < 2:
        raise ValueError(f"--offline needs at least two tasks (the other task's prompt is the control), got {tasks}")
    else:
        partner = {t: tasks[(tasks.index(t) + 1) % len(tasks)] for t in tasks}
    pools = {t: index.get(t, ([], {}))[0] for t in tasks}
    candidates = {t: [b for b in pool if query_inits is None or index[t][1][b] in set(query_inits)]
                  for t, pool in pools.items()}
    for t, pool in pools.items():
        if len(pool) < queries:
            raise ValueError(f"task {t!r}: {len(pool)} demonstration bags under {bag_root}, {queries} queries "
                             "requested")
        if len(candidates[t]) < queries:
            raise ValueError(f"task {t!r}: {len(candidates[t])} demonstration bags from the query init states "
                             f"{_span(query_inits)} under {bag_root}, {queries} queries requested")
    cache: dict[Path, object] = {}

    def episode(path: Path):
        if path not in cache:
            cache[path] = read_episode(path)
        return cache[path]

    rows = []
    for label, ckpt in checkpoints:
        policy = load_policy(ckpt)
        digest = checkpoint_digest(ckpt)[:16]
        size = policy.config.encoder.image_size
        for task in tasks:
            rng = np.random.default_rng(_seed(task, seed, "queries"))
            cands = candidates[task]
            picked = [cands[i] for i in sorted(rng.choice(len(cands), size=queries, replace=False))]
            other = partner[task]
            for q in picked:
                query = episode(q)
                if query.image_size != (size, size):
                    raise ValueError(f"{q}: images are {query.image_size[0]}x{query.image_size[1]}, {label} "
                                     f"expects {size}x{size}")
                for n in prompt_demos:
                    if scene_mode:
                        prompts = dict(zip((task, other), draw_paired(
                            index, task, other, n, q, task, seed, "offline-scene", q.name, n)))
                    else:
                        prompts = {pt: draw(pools[pt], n, q if pt == task else None, pt, seed, "offline", q.name, n)
                                   for pt in (task, other)}
                    for prompt_task in (task, other):
                        bags = prompts[prompt_task]
                        t0 = time.perf_counter()
                        l1 = query_l1(policy, [episode(b) for b in bags], query)
                        rows.append({"model": label, "checkpoint_sha256": digest, "task": task,
                                     "prompt_task": "same" if prompt_task == task else "other",
                                     "prompt_demos": n, "seed": seed, "query_bag": q.name,
                                     "query_steps": len(query), "l1": round(l1, 5),
                                     "seconds": round(time.perf_counter() - t0, 2)})
                        if scene_mode:  # which task the control was, and the query's scene
                            rows[-1].update(other_task=other, query_init=index[task][1][q],
                                            prompt_inits=" ".join(str(index[prompt_task][1][b]) for b in bags))
                        if not quiet:
                            r = rows[-1]
                            print(f"{label:<10} {task[:40]:<40} N={n:<3} {r['prompt_task']:<5} prompt  "
                                  f"L1 {l1:.4f}  ({r['seconds']:.1f} s)", flush=True)
    return rows


def _span(inits: list[int] | None) -> str:
    if not inits:
        return "(all)"
    return f"{min(inits)}-{max(inits)}" if list(inits) == list(range(min(inits), max(inits) + 1)) else \
        ",".join(map(str, inits))


def _scene_partners(tasks: list[str], index: dict, skip_missing: bool, quiet: bool) -> tuple[list[str], dict]:
    """The tasks kept for the same-scene control and each one's other task (swap.swap_pairs' rule)."""
    kept = [t for t in tasks if t in index]
    missing = [t for t in tasks if t not in index]
    if missing and not skip_missing:
        raise ValueError(f"task {missing[0]!r}: 0 demonstration bags under the bag root")
    groups = scene_groups(kept)
    alone = [t for t in kept if len(groups[scene_of(t)]) < 2]
    if alone and not skip_missing:
        raise ValueError(f"task {alone[0]!r}: no other task of its scene among the tasks with bags (the "
                         f"same-scene control needs two tasks per scene, e.g. --suite libero_object_ambiguous)")
    kept = [t for t in kept if t not in alone]
    if not quiet and (missing or alone):
        print(f"offline, same-scene control: left out {len(missing)} tasks without (enough) bags and "
              f"{len(alone)} alone in their scene", flush=True)
    if not kept:
        raise ValueError("--other-prompt scene: no scene has two tasks with demonstration bags")
    return kept, dict(swap_pairs(kept, kept))


def summarize(rows: list[dict]) -> list[dict]:
    """Per (model, prompt task, N): mean +- std of the query L1 over every query of every task.

    Rows of same-task prompts also get the paired gain over the other-task prompt on the same query
    (``gain_vs_other``: mean other - same L1, ``gain_se`` its standard error, ``same_better``: on how
    many queries the same-task prompt gave the lower error).
    """
    by, pairs = defaultdict(list), defaultdict(dict)
    for r in rows:
        n, l1 = int(r["prompt_demos"]), float(r["l1"])
        by[(r["model"], r["prompt_task"], n)].append(l1)
        pairs[(r["model"], n)].setdefault((r["task"], r["query_bag"]), {})[r["prompt_task"]] = l1
    out = []
    for (m, pt, n), v in sorted(by.items()):
        row = {"model": m, "prompt_task": pt, "prompt_demos": n, "queries": len(v),
               "l1_mean": round(float(np.mean(v)), 4), "l1_std": round(float(np.std(v)), 4),
               "gain_vs_other": "", "gain_se": "", "same_better": ""}
        gains = np.array([q["other"] - q["same"] for q in pairs[(m, n)].values() if len(q) == 2])
        if pt == "same" and len(gains):
            row.update(gain_vs_other=round(float(gains.mean()), 4), same_better=f"{int((gains > 0).sum())}/{len(gains)}",
                       gain_se=round(float(gains.std(ddof=1) / np.sqrt(len(gains))), 4) if len(gains) > 1 else "")
        out.append(row)
    return out


def plot(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib  # deferred: slow to import, and only the plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: after the back-end is chosen

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for i, model in enumerate(sorted({s["model"] for s in summary})):
        for pt, style in (("same", "-"), ("other", "--")):
            pts = sorted((s["prompt_demos"], s["l1_mean"], s["l1_std"]) for s in summary
                         if s["model"] == model and s["prompt_task"] == pt)
            if not pts:
                continue
            xs, ms, sd = (np.array(v) for v in zip(*pts))
            ax.errorbar(xs, ms, yerr=sd, fmt=style, marker="o", color=f"C{i}", capsize=3,
                        label=f"{model}, {'same-task' if pt == 'same' else 'other-task'} prompt")
    ns = sorted({s["prompt_demos"] for s in summary})
    ax.set_xscale("log", base=2)
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.set_xlabel("N_test (prompt demonstrations)")
    ax.set_ylabel("query action L1 (normalised)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_csv(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def report(out: Path, title: str) -> list[dict]:
    """summary.csv and plot.png from ``out``/queries.csv; prints the table. Returns the summary."""
    with open(out / "queries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summary = summarize(rows)
    write_csv(summary, out / "summary.csv")
    plot(summary, out / "plot.png", title)
    print(f"{'model':<10} {'prompt':<6} {'N':>3} {'L1 mean':>8} {'std':>7} {'queries':>7}   gain vs other-task prompt")
    for s in summary:
        gain = (f"{s['gain_vs_other']:+.4f} +- {s['gain_se']} (se), better on {s['same_better']}"
                if s["gain_vs_other"] != "" else "")
        print(f"{s['model']:<10} {s['prompt_task']:<6} {s['prompt_demos']:>3} {s['l1_mean']:>8.4f} "
              f"{s['l1_std']:>7.4f} {s['queries']:>7}   {gain}")
    print(f"wrote {out}/summary.csv, plot.png")
    return summary


def title(suite: str, other_prompt: str) -> str:
    """The plot's title of a sweep (``other_prompt``: "task" or "scene")."""
    if other_prompt == "scene":
        return f"query action L1 after N prompt demos ({suite}, training scenes; control: same-scene task)"
    return f"query action L1 after N prompt demos ({suite}, unseen tasks)"
