"""Summaries and plots of an evaluation's episodes.jsonl (every figure traceable to episodes)."""
from __future__ import annotations

import csv
import textwrap
from collections import defaultdict
from pathlib import Path

import numpy as np


def summarize(rows: list[dict], x: str) -> list[dict]:
    """Per (label, x value): success (or score) rate per seed, then mean +- std over seeds.

    Args:
        rows: episode rows from a ResultsFile.
        x: the swept field (prompt_demos, dilation, gamma or label).

    Returns:
        rows {"label", x, "seeds", "episodes", "rate_mean", "rate_std", "per_seed"} sorted by label, x.
    """
    by: dict = defaultdict(lambda: defaultdict(list))
    for r in rows:
        key = (r["model"], r[x] if x != "label" else r["model"])
        by[key][r["seed"]].append(float(r["score"]))
    out = []
    for (label, xv), seeds in sorted(by.items(), key=lambda kv: (kv[0][0], kv[0][1])):
        rates = [100.0 * float(np.mean(v)) for _, v in sorted(seeds.items())]
        out.append({"label": label, x: xv, "seeds": len(rates), "episodes": sum(map(len, seeds.values())),
                    "rate_mean": round(float(np.mean(rates)), 2),
                    "rate_std": round(float(np.std(rates)), 2) if len(rates) > 1 else 0.0,
                    "per_seed": " ".join(f"{r:.1f}" for r in rates)})
    return out


def format_table(summary: list[dict], x: str) -> str:
    lines = [f"{'model':<24} {x:>12} {'success %':>16} {'seeds':>5} {'episodes':>8}"]
    for s in summary:
        lines.append(f"{s['label']:<24} {str(s[x]):>12} {s['rate_mean']:>8.1f} +- {s['rate_std']:<5.1f} "
                     f"{s['seeds']:>5} {s['episodes']:>8}")
    return "\n".join(lines)


def write_csv(summary: list[dict], path: Path) -> None:
    if not summary:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)


def plot(summary: list[dict], x: str, title: str, path: Path) -> None:
    """A line plot per model over x (bars when x is the model label), mean +- std over seeds."""
    import matplotlib  # deferred: slow to import, and only the plots need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: after the back-end is chosen

    curves = sorted({s["label"] for s in summary}) if x != "label" else []
    many = len(curves) > 4  # then the legend goes beside the axes, where it hides no curve
    fig, ax = plt.subplots(figsize=(8.5 if many else 6, 4), dpi=120)
    if x == "label":
        labels = [s["label"] for s in summary]
        ax.bar(labels, [s["rate_mean"] for s in summary], yerr=[s["rate_std"] for s in summary], capsize=4)
        ax.set_xlabel("model")
        plt.setp(ax.get_xticklabels(), rotation=20, ha="right")
    else:
        colours = plt.get_cmap("tab20" if len(curves) > 10 else "tab10")
        for i, label in enumerate(curves):
            pts = sorted((s[x], s["rate_mean"], s["rate_std"]) for s in summary if s["label"] == label)
            xs, ms, sd = (np.array(v) for v in zip(*pts))
            colour = colours(i % colours.N)
            ax.errorbar(xs, ms, yerr=sd, marker="o", capsize=3, label=label, color=colour)
            ax.fill_between(xs, ms - sd, ms + sd, alpha=0.15, color=colour)
        if x in ("prompt_demos", "dilation"):
            ax.set_xscale("log", base=2)
            ax.set_xticks(sorted({s[x] for s in summary}), [str(v) for v in sorted({s[x] for s in summary})])
        ax.set_xlabel({"prompt_demos": "N_test (prompt demonstrations)", "dilation": "time dilation alpha",
                       "gamma": "beta-scaling gamma"}.get(x, x))
        if many:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        else:
            ax.legend()
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title("\n".join(textwrap.wrap(title, 80)), fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
