"""Why longer prompts hurt RoboSSM (issue 30, item 2): what a prompt of N demos does to the Longhorn state.

For each unseen task and N in --n, prompts of N demos are drawn from the task's pool (the last 2 of them are
also the 2-demo prompt the model was trained with), prefilled at each gamma, and then 4 held-out query demos
of the same task are teacher-forced. Written per (task, N, gamma):
  state_norm_l<i>   ||s|| of layer i's SSM state after the prompt
  drift_l<i>        ||s_N - s_2|| / ||s_2||: s_2 the state after the prompt's last 2 demos at gamma 1
  slow_frac_l<i>    fraction of the state's (channel, key) elements whose mean per-step decay over the prompt
                    keeps more than half of a value written a demo earlier (136 steps): memory across demos
  l1                the query's action L1 (normalised units) after the prompt
  close_err         |first predicted close step - first recorded close step| on the query (steps)
--step-gamma one scales the prefill only (the query steps at gamma 1): not the paper's knob, a variant.
Usage: python results/libero_object_prompt_length/diagnose.py --checkpoint CKPT --bags POOL --out CSV
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

from robossm_ros.data.bag_read import read_episode
from robossm_ros.eval.runner import bags_by_task
from robossm_ros.models import longhorn
from robossm_ros.models.checkpoint import load_policy
from robossm_ros.models.conditioning import prompt_state

GRIPPER = 6
DEMO_STEPS = 136


class Capture:
    """Records, per Longhorn layer call, the mean per-step decay of each (channel, key) state element."""

    def __init__(self):
        self.calls: list[torch.Tensor] = []
        self._orig = longhorn.longhorn_core

    def __enter__(self):
        def core(x, k, q, beta, z, D, s, gamma, opts):
            eps = longhorn.longhorn_eps(beta, k, gamma)  # (B, T, d)
            w = eps.unsqueeze(-1) * (k * k).unsqueeze(-2)  # (B, T, d, m)
            self.calls.append(torch.log1p(-w.clamp(max=1 - 1e-7)).mean(1)[0])  # mean log-decay per step (d, m)
            return self._orig(x, k, q, beta, z, D, s, gamma, opts)
        longhorn.longhorn_core = core
        return self

    def __exit__(self, *exc):
        longhorn.longhorn_core = self._orig


def first_close(actions: np.ndarray) -> int:
    idx = np.nonzero(actions[:, GRIPPER] > 0)[0]
    return int(idx[0]) if len(idx) else len(actions)


def write_csv(path: str, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--bags", required=True)
    ap.add_argument("--n", default="1,2,4,8,16,28")
    ap.add_argument("--gamma", default="1,0.75,0.5,0.25")
    ap.add_argument("--queries", type=int, default=4)
    ap.add_argument("--draws", type=int, default=2, help="prompt draws per (task, N)")
    ap.add_argument("--step-gamma", choices=("same", "one"), default="same",
                    help="same: the query runs at the prompt's gamma (the paper's knob); one: gamma scales the "
                         "prefill only, the query runs at 1")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    policy = load_policy(a.checkpoint)
    ns = [int(x) for x in a.n.split(",")]
    gammas = [float(x) for x in a.gamma.split(",")]
    rows = []
    for task, (bags, _) in sorted(bags_by_task(a.bags).items()):
        bags = sorted(bags)
        queries, pool = bags[:a.queries], bags[a.queries:]
        eps_q = [read_episode(p) for p in queries]
        eps_pool = [read_episode(p) for p in pool]
        rng = np.random.default_rng(0)
        for draw in range(a.draws):
            order = rng.permutation(len(eps_pool))
            for n in ns:
                prompt = [eps_pool[i] for i in order[:n]]
                base = prompt_state(policy, prompt[-2:]) if n >= 2 else None
                for g in gammas:
                    with Capture() as cap:
                        st = prompt_state(policy, prompt, gamma=g)
                    row = {"task": task.split("_the_")[1].split("_and")[0], "draw": draw, "n": n, "gamma": g,
                           "step_gamma": a.step_gamma}
                    for i, s in enumerate(st.backbone.ssm):
                        row[f"state_norm_l{i}"] = float(s.norm())
                        if base is not None:
                            b = base.backbone.ssm[i]
                            row[f"drift_l{i}"] = float((s - b).norm() / b.norm())
                        keep = torch.exp(cap.calls[i] * DEMO_STEPS)
                        row[f"slow_frac_l{i}"] = float((keep > 0.5).float().mean())
                    l1s, cerr = [], []
                    norm = policy.normalizer
                    for q in eps_q:
                        pred = policy.predict_actions(q, st, gamma=g if a.step_gamma == "same" else 1.0)
                        tgt = np.asarray(q.actions, np.float64)
                        l1s.append(float((norm.actions(torch.from_numpy(pred)) -
                                          norm.actions(torch.from_numpy(tgt))).abs().mean()))
                        cerr.append(abs(first_close(pred) - first_close(tgt)))
                    row["l1"], row["close_err"] = float(np.mean(l1s)), float(np.mean(cerr))
                    rows.append(row)
                    write_csv(a.out, rows)  # after every row: a stopped run keeps what it measured
                    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()
                                   if not k.startswith("slow") or k.endswith("l0")), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
