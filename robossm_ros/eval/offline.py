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
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from robossm_ros.eval.protocol import _seed


def query_l1(policy, prompt: list, query) -> float:
    """Mean |predicted - recorded| action of ``query`` after ``prompt``, in normalised action units."""
    import torch

    state = policy.prefill(prompt) if prompt else policy.initial_state()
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


def offline_sweep(checkpoints: list[tuple[str, str]], bag_root: str | Path, tasks: list[str],
                  prompt_demos: list[int], queries: int, seed: int = 0, quiet: bool = False) -> list[dict]:
    """One row per (model, query task, prompt task, N, query bag): {"l1", ...}.

    Raises:
        ValueError: a task with no bags, fewer than ``queries`` + N bags, or fewer than two tasks.
    """
    from robossm_ros.data.bagio import read_episode
    from robossm_ros.eval.runner import task_bags
    from robossm_ros.models.checkpoint import checkpoint_digest, load_policy

    if len(tasks) < 2:
        raise ValueError(f"--offline needs at least two tasks (the other task's prompt is the control), got {tasks}")
    pools = {t: task_bags(bag_root, t)[0] for t in tasks}
    for t, pool in pools.items():
        if len(pool) < queries:
            raise ValueError(f"task {t!r}: {len(pool)} demonstration bags under {bag_root}, {queries} queries "
                             "requested")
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
            picked = [pools[task][i] for i in sorted(rng.choice(len(pools[task]), size=queries, replace=False))]
            other = tasks[(tasks.index(task) + 1) % len(tasks)]
            for q in picked:
                query = episode(q)
                if query.image_size != (size, size):
                    raise ValueError(f"{q}: images are {query.image_size[0]}x{query.image_size[1]}, {label} "
                                     f"expects {size}x{size}")
                for n in prompt_demos:
                    for prompt_task in (task, other):
                        bags = draw(pools[prompt_task], n, q if prompt_task == task else None,
                                    prompt_task, seed, "offline", q.name, n)
                        t0 = time.perf_counter()
                        l1 = query_l1(policy, [episode(b) for b in bags], query)
                        rows.append({"model": label, "checkpoint_sha256": digest, "task": task,
                                     "prompt_task": "same" if prompt_task == task else "other",
                                     "prompt_demos": n, "seed": seed, "query_bag": q.name,
                                     "query_steps": len(query), "l1": round(l1, 5),
                                     "seconds": round(time.perf_counter() - t0, 2)})
                        if not quiet:
                            r = rows[-1]
                            print(f"{label:<10} {task[:40]:<40} N={n:<3} {r['prompt_task']:<5} prompt  "
                                  f"L1 {l1:.4f}  ({r['seconds']:.1f} s)", flush=True)
    return rows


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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


def _write(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def report(out: Path, title: str) -> list[dict]:
    """summary.csv and plot.png from ``out``/queries.csv; prints the table. Returns the summary."""
    with open(out / "queries.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    summary = summarize(rows)
    _write(summary, out / "summary.csv")
    plot(summary, out / "plot.png", title)
    print(f"{'model':<10} {'prompt':<6} {'N':>3} {'L1 mean':>8} {'std':>7} {'queries':>7}   gain vs other-task prompt")
    for s in summary:
        gain = (f"{s['gain_vs_other']:+.4f} +- {s['gain_se']} (se), better on {s['same_better']}"
                if s["gain_vs_other"] != "" else "")
        print(f"{s['model']:<10} {s['prompt_task']:<6} {s['prompt_demos']:>3} {s['l1_mean']:>8.4f} "
              f"{s['l1_std']:>7.4f} {s['queries']:>7}   {gain}")
    print(f"wrote {out}/summary.csv, plot.png")
    return summary


def main(argv: list[str] | None = None) -> int:
    from robossm_ros.eval.cli import _checkpoints, _ints
    from robossm_ros.sim import suites

    p = argparse.ArgumentParser(prog="robossm eval --offline", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", action="append", default=[], metavar="[LABEL=]PATH")
    p.add_argument("--bags", help="directory of the test tasks' demonstration bags")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--tasks", nargs="+", help="tasks (default: the suite's test split)")
    p.add_argument("--prompt-demos", type=_ints, default=[1, 2, 4, 8, 16, 31])
    p.add_argument("--queries", type=int, default=4, help="held-out query demonstrations per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", default="results/libero_object_offline")
    p.add_argument("--report", metavar="DIR", help="only summarise DIR/queries.csv")
    args = p.parse_args(argv)
    title = f"query action L1 after N prompt demos ({args.suite}, unseen tasks)"
    if args.report:
        if not (Path(args.report) / "queries.csv").is_file():
            print(f"robossm eval --offline: no {Path(args.report) / 'queries.csv'}", file=sys.stderr)
            return 1
        report(Path(args.report), title)
        return 0
    if not args.checkpoint or not args.bags:
        print("robossm eval --offline: --checkpoint and --bags are required", file=sys.stderr)
        return 1
    import torch

    torch.set_num_threads(max(1, args.threads))
    tasks = args.tasks or suites.list_tasks(args.suite, "test")
    out = Path(args.out)
    try:
        rows = offline_sweep(_checkpoints(args.checkpoint), args.bags, tasks, args.prompt_demos, args.queries,
                             args.seed)
    except (ValueError, FileNotFoundError) as exc:
        print(f"robossm eval --offline: {exc}", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(vars(args) | {"tasks": tasks}, indent=1) + "\n")
    _write(rows, out / "queries.csv")
    report(out, title)
    return 0
