"""``robossm bench scan``: the Longhorn whole-sequence implementations measured against each other.

Inference (batch 1, a long prompt) and training (forward + backward at batch 4) of the scan alone
(:func:`longhorn_scan` from eps; the model's path computes eps inside the fused kernel, the same work), by
default at the paper's inner width (d_inner 1024, d_state 16). Side by side: the fused numba scan (the default
of ``ScanOptions`` where numba imports), the blockwise loop compiled and eager (the fallback and reference),
and the chunked log-space scan. Each row gives its torch and numba thread counts and its speed-up over the
eager blockwise loop in the same mode. ``first_s`` is the first call: torch.compile's compilation, or for the
fused scan numba's compile-or-load (call :func:`longhorn_fused.warm_up` at start-up to pay it there). Peak
memory is the process's resident high-water mark while the configuration runs (Linux only; reset before each).
"""
from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import torch
from tqdm import tqdm

from robossm_ros.models import longhorn_fused
from robossm_ros.models.longhorn import ScanOptions, longhorn_eps, longhorn_scan

CONFIGS = (ScanOptions("blockwise", 32), ScanOptions("blockwise", 32, compile=True), ScanOptions("chunked", 16),
           ScanOptions("chunked", 32))
"""Always measured (the first is the baseline of the speed-up column); the fused scan is added where numba
imports (it cannot be constructed otherwise)."""


def configs(compile: bool = True) -> list[ScanOptions]:
    """The configurations to time: the fused scan (if numba imports) and CONFIGS (the compiled one only if
    ``compile``)."""
    fused = [ScanOptions("fused", 32)] if longhorn_fused.fused_available() else []
    return fused + [o for o in CONFIGS if compile or not o.compile]


def _reset_peak() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _peak_gb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1e6
    except OSError:
        pass
    return float("nan")


def _inputs(B, T, d, m, grad):
    g = torch.Generator().manual_seed(0)
    x, k, q = (torch.randn(B, T, n, generator=g) for n in (d, m, m))
    k = k / 4
    eps = longhorn_eps(torch.sigmoid(torch.randn(B, T, d, generator=g)), k)
    ts = [x, k, q, eps]
    return [t.requires_grad_() for t in ts] if grad else ts


def time_config(opts: ScanOptions, B: int, T: int, d: int, m: int, train: bool, repeats: int = 3) -> dict:
    """Time ``longhorn_scan`` with ``opts`` on x (B, T, d), k, q (B, T, m): forward only under no_grad
    (``train`` False) or forward + backward. Returns one row (times in seconds)."""
    x, k, q, eps = _inputs(B, T, d, m, train)
    s0 = torch.zeros(B, d, m)

    def once():
        if train:
            y, s = longhorn_scan(x, k, q, eps, s0, opts)
            (y.square().mean() + s.square().mean()).backward()
        else:
            with torch.no_grad():
                longhorn_scan(x, k, q, eps, s0, opts)
    _reset_peak()
    t = time.perf_counter()
    once()  # includes torch.compile / numba's compile-or-load on first use
    first = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        once()
        ts.append(time.perf_counter() - t)
    numba_threads = longhorn_fused.threads_for(B, T, d, m) if opts.scan == "fused" else None
    return {"scan": opts.scan, "block": opts.block, "compile": opts.compile, "mode": "train" if train else "infer",
            "batch": B, "steps": T, "d_inner": d, "d_state": m, "threads": torch.get_num_threads(),
            "numba_threads": numba_threads, "first_s": first, "median_s": statistics.median(ts),
            "peak_rss_gb": _peak_gb()}


def _add_speedups(rows: list[dict]) -> None:
    """``x_eager``: the eager blockwise loop's median over the row's, in the same mode (None without it)."""
    base = {r["mode"]: r["median_s"] for r in rows if r["scan"] == "blockwise" and not r["compile"]}
    for r in rows:
        r["x_eager"] = base[r["mode"]] / r["median_s"] if r["mode"] in base and r["median_s"] > 0 else None


def run(infer_steps: int = 6400, train_steps: int = 750, train_batch: int = 4, d_inner: int = 1024,
        d_state: int = 16, json_path: str | None = None, compile: bool = True) -> list[dict]:
    """Time every configuration of :func:`configs`, inference then training; print a table whose every line
    names the thread counts; optionally write the rows as JSON."""
    rows = []
    todo = configs(compile)
    jobs = [(o, False) for o in todo] + [(o, True) for o in todo]
    for opts, train in tqdm(jobs, desc="bench scan", unit="config"):
        B, T = (train_batch, train_steps) if train else (1, infer_steps)
        rows.append(time_config(opts, B, T, d_inner, d_state, train))
    _add_speedups(rows)
    note = "" if longhorn_fused.fused_available() else f"; fused scan skipped: {longhorn_fused.unavailable_reason()}"
    print(f"threads {torch.get_num_threads()} (torch), d_inner {d_inner}, d_state {d_state}{note}")
    print(f"{'mode':6} {'B':>2} {'T':>5} {'scan':10} {'block':>5} {'compiled':>8} {'threads':>7} {'numba':>5} "
          f"{'first_s':>8} {'median_s':>8} {'us/step':>8} {'x_eager':>7} {'peak_GB':>7}")
    for r in rows:
        nb = "-" if r["numba_threads"] is None else str(r["numba_threads"])
        speed = "-" if r["x_eager"] is None else f"{r['x_eager']:.3g}"
        print(f"{r['mode']:6} {r['batch']:>2} {r['steps']:>5} {r['scan']:10} {r['block']:>5} {str(r['compile']):>8} "
              f"{r['threads']:>7} {nb:>5} {r['first_s']:>8.2f} {r['median_s']:>8.4f} "
              f"{r['median_s'] / r['steps'] * 1e6:>8.1f} {speed:>7} {r['peak_rss_gb']:>7.2f}")
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(rows, indent=2) + "\n")
    return rows
