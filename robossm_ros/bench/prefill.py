"""``robossm bench prefill``: a fresh process's first prompt prefill against a warm one, per scan path.

A robot operator pays the first prefill on every node start. Each configuration runs in its own new
Python process (an empty inductor cache; numba's on-disk cache as installed, or an empty one with
``--cold-numba``): load the checkpoint, build ``demos`` demonstrations of ``demo_len`` steps, then time
the first ``policy.prefill`` of all of them and the next ``reps`` (warm). Paths: ``blockwise`` (eager),
``blockwise+compile`` (torch.compile'd blocks: the whole-sequence path before the fused scan),
``fused`` (the numba kernels, loaded from the disk cache) and ``fused+warm_up`` (the same after
``policy.warm_up()``, which a node runs before it reports ready: the first prefill an operator waits for).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

PATHS = {"blockwise": ("blockwise", False), "blockwise+compile": ("blockwise", True), "fused": ("fused", False),
         "fused+warm_up": ("fused", False)}
"""path -> (scan, compile); ``fused+warm_up`` is what a node does: ``policy.warm_up()`` before the first prefill."""


def _child(checkpoint: str, path: str, demos: int, demo_len: int, reps: int, threads: int) -> dict:
    t0 = time.perf_counter()  # load_s: a fresh process's start-up, its imports included
    import torch  # deferred: counted in load_s

    from robossm_ros.data.cli import synthetic_episode  # deferred: counted in load_s
    from robossm_ros.models.checkpoint import load_policy  # deferred: counted in load_s

    torch.set_num_threads(threads)
    policy = load_policy(checkpoint)
    scan, compile_ = PATHS[path]
    policy.set_runtime(scan=scan, compile=compile_)
    size = policy.config.encoder.image_size
    prompt = [synthetic_episode(steps=demo_len, image_size=size, seed=i, noise=0) for i in range(demos)]
    ready_s = time.perf_counter() - t0
    warm_up_s = 0.0
    if path == "fused+warm_up":
        t = time.perf_counter()
        policy.warm_up()
        warm_up_s = time.perf_counter() - t
    times = []
    with torch.inference_mode():
        for _ in range(reps + 1):
            t = time.perf_counter()
            policy.prefill(prompt)
            times.append(time.perf_counter() - t)
    return {"path": path, "threads": threads, "demos": demos, "prompt_steps": demos * demo_len,
            "first_prefill_s": times[0], "warm_prefill_s": statistics.median(times[1:]),
            "first_over_warm": times[0] / statistics.median(times[1:]), "load_s": ready_s, "warm_up_s": warm_up_s}


def run(checkpoint: str = "pretrained:robossm_libero_object", paths=tuple(PATHS), demos: int = 32,
        demo_len: int = 136, reps: int = 2, threads: int = 2, cold_numba: bool = False,
        json_path: str | None = None) -> list[dict]:
    rows = []
    print(f"robossm bench prefill: {checkpoint}, {demos} demos x {demo_len} steps, {threads} thread(s), each path in "
          f"a fresh process (empty inductor cache{', empty numba cache' if cold_numba else ''})")
    print(f"{'path':18s} {'thr':>3s} {'first_s':>8s} {'warm_s':>7s} {'first/warm':>10s} {'warm_up_s':>9s}")
    for path in paths:
        with tempfile.TemporaryDirectory(prefix="robossm-prefill-") as tmp:
            env = dict(os.environ, TORCHINDUCTOR_CACHE_DIR=os.path.join(tmp, "inductor"))
            if cold_numba:
                env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "numba")
            cmd = [sys.executable, "-m", "robossm_ros.bench.prefill", "--child", checkpoint, path, str(demos),
                   str(demo_len), str(reps), str(threads)]
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
            if r.returncode != 0:
                raise RuntimeError(f"bench prefill: the {path} process failed: {r.stderr.strip()[-2000:]}")
            row = json.loads(r.stdout.strip().splitlines()[-1])
        row["cold_numba"] = cold_numba
        rows.append(row)
        print(f"{path:18s} {row['threads']:3d} {row['first_prefill_s']:8.3f} {row['warm_prefill_s']:7.3f} "
              f"{row['first_over_warm']:10.2f} {row['warm_up_s']:9.2f}", flush=True)
    if json_path:
        with open(json_path, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":  # the child process of run()
    p = argparse.ArgumentParser()
    p.add_argument("--child", nargs=6, required=True)
    a = p.parse_args()
    ck, path, n, length, reps, thr = a.child
    print(json.dumps(_child(ck, path, int(n), int(length), int(reps), int(thr))))
