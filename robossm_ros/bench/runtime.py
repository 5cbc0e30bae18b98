"""Runtime benchmark (the paper's Fig. 10, measured on this machine): RoboSSM vs ICRT, prompt prefill and
per-step control latency as the prompt grows, plus a measured matmul roofline.

What a "step" is: ``policy.step(obs, state)`` exactly as the robot calls it — input checks, the two camera
CNNs + proprio MLP, the backbone's one-token update, the action head and un-normalisation. The backbone
alone is reported too (``backbone_step_ms_median``), since the encoder cost is the same for both models.
Weights are random (timing does not depend on them); observations are random 64 px images.
"""
from __future__ import annotations

import json
import statistics
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from robossm_ros.data.contract import load_contract
from robossm_ros.data.episode import Episode
from robossm_ros.models.icrt import ICRTConfig, ICRTPolicy
from robossm_ros.models.linear import linear, plain_products
from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.policy_encoding import PREFILL_ENCODE_CHUNK
from robossm_ros.models.policy_inputs import episode_tensors
from robossm_ros.models.robossm import RoboSSMConfig, RoboSSMPolicy

MODELS = {"robossm": (RoboSSMPolicy, RoboSSMConfig), "icrt": (ICRTPolicy, ICRTConfig)}
GEMM_SHAPES = ((2048, 512, 2048), (6400, 512, 2048), (6400, 1024, 512), (1024, 1024, 1024))


@dataclass
class RuntimeRow:
    model: str
    prompt_demos: int
    prefill_s: float
    step_ms_median: float
    step_ms_p99: float
    total_s: float
    """prefill_s + the sum of the measured control steps."""
    backbone_step_ms_median: float
    backbone_step_ms_p99: float
    backbone_total_s: float
    """The backbone alone (one-token update from the same state; prefill over precomputed embeddings):
    what differs between the two models, without the shared encoder."""
    prompt_steps: int
    prefill_encode_s: float
    prefill_backbone_s: float
    """The two parts of prefill timed separately (CNN over all frames; backbone over the embeddings)."""
    prefill_gflop: float
    backbone_gflop: float
    """Matmul/conv work of the prefill and of its backbone part (torch's FLOP counter; attention added)."""
    roofline_s: float
    backbone_roofline_s: float
    """prefill_gflop and backbone_gflop at the measured float32 product peak (the faster engine): the fastest
    the machine could do them."""
    backbone_step_mb: float = 0.0
    """Bytes one backbone step must read at least: every backbone weight once, plus the state (Longhorn's
    conv + SSM state; ICRT's keys and values of every past token). A batch-1 step is bound by this
    memory traffic, not by arithmetic, so the ratio of two models' step_mb bounds their step-time ratio."""


def measure_matmul_peak(repeats: int = 5) -> dict:
    """Best float32 product throughput (GFLOP/s) at the thread count in effect, over shapes like the
    prefill's, for each engine the models use (:mod:`robossm_ros.models.linear`): ``mkl`` (``F.linear``)
    and ``onednn`` (large inference products; on AMD CPUs the faster of the two)."""
    out = {}
    engines = {"mkl": F.linear, **({"onednn": linear} if torch.backends.mkldnn.is_available() else {})}
    for engine, fn in engines.items():
        for m, k, n in GEMM_SHAPES:
            a, w = torch.randn(m, k), torch.randn(n, k)
            with plain_products() if engine == "mkl" else nullcontext(), torch.no_grad():
                fn(a, w)
                best = float("inf")
                for _ in range(repeats):
                    t = time.perf_counter()
                    fn(a, w)
                    best = min(best, time.perf_counter() - t)
            out[f"{engine} {m}x{k}x{n}"] = 2 * m * k * n / best / 1e9
    return out


def random_episodes(n: int, length: int, image_size: int, seed: int = 0) -> list[Episode]:
    r = np.random.default_rng(seed)
    eps = []
    for _ in range(n):
        img = lambda: r.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8)  # noqa: E731
        eps.append(Episode(img(), img(), r.normal(size=(length, 7)), r.uniform(0, 0.04, (length, 2)),
                           r.uniform(-1, 1, (length, 7)),
                           np.arange(length, dtype=np.int64) * load_contract().period_ns))
    return eps


def _attention_gflop(policy: SequencePolicy, start: int, length: int) -> float:
    """QK^T and AV work of a causal prefill of ``length`` tokens after ``start`` (the FLOP counter skips SDPA)."""
    if policy.model_type != "icrt":
        return 0.0
    keys = length * start + length * (length + 1) / 2  # sum over queries of the keys each one sees
    return policy.config.n_layer * 2 * 2 * keys * policy.config.d_model / 1e9


def _count_gflop(fn) -> float:
    with plain_products(), FlopCounterMode(display=False) as fc:  # the counter sees ATen's products only
        fn()
    return fc.get_total_flops() / 1e9


def _prefill_parts(policy: SequencePolicy, prompt: list[Episode]):
    """Closures timing the prefill's two parts separately: the CNN over all frames, the backbone over them."""
    device = policy.head[0].weight.device
    tensors = [episode_tensors(e, policy.config.encoder.image_size, device, "prompt") for e in prompt]

    @torch.no_grad()
    def embed():
        return torch.cat([policy.embed_frames(*t, None, chunk=PREFILL_ENCODE_CHUNK) for t in tensors], 1)
    return embed


def _gflop(policy: SequencePolicy, prompt: list[Episode], h: torch.Tensor) -> tuple[float, float]:
    """(whole prefill, backbone part) GFLOP, counted on an eager run (the counter cannot see compiled code)."""
    opts = getattr(policy.backbone, "scan_options", None)
    if opts is not None:
        policy.set_runtime(compile=False)
    try:
        total = _count_gflop(lambda: policy.prefill(prompt))
        with torch.no_grad():
            bb = _count_gflop(lambda: policy.backbone(h, None))
    finally:
        if opts is not None:
            policy.set_runtime(compile=opts.compile)
    attn = _attention_gflop(policy, 0, h.shape[1])
    return total + attn, bb + attn


def step_traffic_mb(policy: SequencePolicy, state) -> float:
    """MB a one-token backbone step reads at least from ``state`` (see RuntimeRow.backbone_step_mb)."""
    weights = sum(p.numel() * p.element_size() for p in policy.backbone.parameters())
    st = state.backbone
    if hasattr(st, "k") and hasattr(st, "length"):  # ICRT's KV cache: the used slots of K and V
        kv = 2 * st.k[:, :, :, :st.length].numel() * st.k.element_size()
    else:  # Longhorn: conv windows and SSM states
        kv = sum(t.numel() * t.element_size() for t in (*st.conv, *st.ssm))
    return (weights + kv) / 1e6


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def bench_models(policies: dict[str, SequencePolicy], pool: list[Episode], prompt_demos: list[int], steps: int,
                 peak_gflops: float) -> list[RuntimeRow]:
    """Time prefill and ``steps`` control steps for every model and prompt size.

    The machine is shared with other processes, so every measurement is interleaved: prefills alternate
    between the models, and each control step t runs for every (prompt size, model) before step t + 1.
    All of them see the same background load, which keeps the ratios honest (and, if anything, penalises
    RoboSSM: ICRT's large KV caches evict its weights from the cache between its steps).
    """
    size = next(iter(policies.values())).config.encoder.image_size
    query = random_episodes(1, steps, size, seed=12345)[0]
    obs = [{"agentview": query.agentview[t], "wrist": query.wrist[t], "proprio": query.proprio[t]}
           for t in range(steps)]
    for p in policies.values():  # warm-up (and compile, if enabled) outside the timings
        p.step(obs[0], p.prefill(pool[:1]))
    keys = [(n, name) for n in prompt_demos for name in policies]
    prefill, enc, bb_pre, state, emb, flops = ({} for _ in range(6))
    bar = tqdm(total=len(keys) * 2 + 2 * steps, desc="bench runtime", unit="job")
    for n in prompt_demos:
        prompt = pool[:n]
        repeats = max(2, min(5, 16 // n))
        embeds = {name: _prefill_parts(p, prompt) for name, p in policies.items()}
        for p in policies.values():
            p.prefill(prompt)  # untimed: the first call at a new length pays page faults / oneDNN set-up
        for _ in range(repeats):
            for name, p in policies.items():
                dt, state[n, name] = _timed(lambda: p.prefill(prompt))
                prefill.setdefault((n, name), []).append(dt)
                dt, emb[n, name] = _timed(embeds[name])
                enc.setdefault((n, name), []).append(dt)
                with torch.no_grad():
                    dt, _ = _timed(lambda: p.backbone(emb[n, name], None))
                bb_pre.setdefault((n, name), []).append(dt)
        for name, p in policies.items():
            flops[n, name] = _gflop(p, prompt, emb[n, name])
            bar.update(2)
    lat = {k: [] for k in keys}
    cur = {k: state[k] for k in keys}
    for o in obs:
        for k in keys:
            dt, (_, cur[k]) = _timed(lambda: policies[k[1]].step(o, cur[k]))
            lat[k].append(dt)
        bar.update(1)
    bb_lat = {k: [] for k in keys}
    with torch.no_grad():
        # One untimed step first: the policy steps above already extended these prefill states, so ICRT's
        # first step from them copies its KV cache (copy-on-write), a cost no real rollout pays.
        cur = {k: policies[k[1]].backbone(emb[k][:, -1:], state[k].backbone)[1] for k in keys}
        for _ in range(steps):
            for k in keys:
                h1 = emb[k][:, -1:]
                dt, (_, cur[k]) = _timed(lambda: policies[k[1]].backbone(h1, cur[k]))
                bb_lat[k].append(dt)
            bar.update(1)
    bar.close()
    rows = []
    for k in keys:
        n, name = k
        pre, bb_s = statistics.median(prefill[k]), statistics.median(bb_pre[k])
        ms, bb_ms = np.array(lat[k]) * 1e3, np.array(bb_lat[k]) * 1e3
        total_gflop, bb_gflop = flops[k]
        rows.append(RuntimeRow(
            model=name, prompt_demos=n, prefill_s=pre, step_ms_median=float(np.median(ms)),
            step_ms_p99=float(np.percentile(ms, 99)), total_s=pre + float(ms.sum() / 1e3),
            backbone_step_ms_median=float(np.median(bb_ms)), backbone_step_ms_p99=float(np.percentile(bb_ms, 99)),
            backbone_total_s=bb_s + float(bb_ms.sum() / 1e3), prompt_steps=int(emb[k].shape[1]),
            prefill_encode_s=statistics.median(enc[k]), prefill_backbone_s=bb_s, prefill_gflop=total_gflop,
            backbone_gflop=bb_gflop, roofline_s=total_gflop / peak_gflops, backbone_roofline_s=bb_gflop / peak_gflops,
            backbone_step_mb=step_traffic_mb(policies[name], state[k])))
    return rows


def format_table(rows: list[RuntimeRow], peak: float) -> str:
    by = {(r.model, r.prompt_demos): r for r in rows}
    ns = sorted({r.prompt_demos for r in rows})
    lines = [f"matmul roofline (measured float32 product peak, best engine): {peak:.0f} GFLOP/s",
             "policy = policy.prefill / policy.step (encoder + backbone + head); bb = backbone only; "
             "times in s, steps in ms",
             f"{'N':>3} {'model':8} {'tokens':>6} {'prefill':>8} {'step_med':>8} {'step_p99':>8} {'total':>7} | "
             f"{'bb_pre':>6} {'bb_step':>7} {'bb_p99':>6} {'bb_tot':>6} | {'enc_s':>6} {'GFLOP':>6} {'roof_s':>6} "
             f"{'pre/roof':>8} {'bb/roof':>7}"]
    for n in ns:
        for m in ("robossm", "icrt"):
            r = by.get((m, n))
            if r is None:
                continue
            lines.append(f"{n:>3} {m:8} {r.prompt_steps:>6} {r.prefill_s:>8.3f} {r.step_ms_median:>8.2f} "
                         f"{r.step_ms_p99:>8.2f} {r.total_s:>7.3f} | {r.prefill_backbone_s:>6.3f} "
                         f"{r.backbone_step_ms_median:>7.2f} {r.backbone_step_ms_p99:>6.2f} "
                         f"{r.backbone_total_s:>6.3f} | "
                         f"{r.prefill_encode_s:>6.3f} {r.prefill_gflop:>6.1f} "
                         f"{r.roofline_s:>6.3f} {r.prefill_s / r.roofline_s:>7.1f}x "
                         f"{r.prefill_backbone_s / r.backbone_roofline_s:>6.1f}x")
        a, b = by.get(("robossm", n)), by.get(("icrt", n))
        if a and b:
            lines.append(f"{'':>3} ICRT/RoboSSM  policy: step {b.step_ms_median / a.step_ms_median:.2f}x, prefill "
                         f"{b.prefill_s / a.prefill_s:.2f}x, total {b.total_s / a.total_s:.2f}x | backbone: step "
                         f"{b.backbone_step_ms_median / a.backbone_step_ms_median:.2f}x, prefill "
                         f"{b.prefill_backbone_s / a.prefill_backbone_s:.2f}x, total "
                         f"{b.backbone_total_s / a.backbone_total_s:.2f}x")
            if a.backbone_step_mb and b.backbone_step_mb:
                lines.append(f"{'':>3} memory traffic per backbone step: ICRT {b.backbone_step_mb:.1f} MB, RoboSSM "
                             f"{a.backbone_step_mb:.1f} MB -> a batch-1 (memory-bound) step ratio of at most "
                             f"~{b.backbone_step_mb / a.backbone_step_mb:.1f}x")
    first, last = by.get(("robossm", ns[0])), by.get(("robossm", ns[-1]))
    if first and last and len(ns) > 1:
        lines.append(f"RoboSSM step(N={ns[-1]})/step(N={ns[0]}): {last.step_ms_median / first.step_ms_median:.2f} "
                     f"(backbone only {last.backbone_step_ms_median / first.backbone_step_ms_median:.2f})")
    return "\n".join(lines)


def run(prompt_demos: list[int], steps: int = 200, demo_len: int = 200, preset: str = "paper",
        compile: bool = True, image_size: int | None = None, json_path: str | None = None,
        models: tuple[str, ...] = ("robossm", "icrt"), seed: int = 0) -> list[RuntimeRow]:
    """Build the models at ``preset`` with random weights and measure; print the table, optionally write JSON."""
    peaks = measure_matmul_peak()
    peak = max(peaks.values())
    print("float32 product GFLOP/s by engine and shape (m x k x n): "
          + ", ".join(f"{k} {v:.0f}" for k, v in peaks.items()))
    print(f"threads {torch.get_num_threads()}, preset {preset!r}, {demo_len}-step demos, {steps} control steps, "
          f"RoboSSM: {'compiled' if compile else 'eager'} blockwise scan and step")
    policies, pool = {}, None
    for name in models:
        cls, cfg_cls = MODELS[name]
        overrides = {} if image_size is None else {"encoder": {**cfg_cls.PRESETS[preset].get("encoder", {}),
                                                              "image_size": image_size}}
        torch.manual_seed(seed)
        policy = cls(cfg_cls.from_name(preset, **overrides)).eval()
        if compile:  # the compiled prefill scan and the compiled control step (both warmed up untimed)
            policy.set_runtime(compile=True, compile_step=True)
        params = policy.num_parameters()
        print(f"{name}: {params['total'] / 1e6:.2f}M parameters (backbone {params['backbone'] / 1e6:.2f}M)")
        policies[name] = policy
    size = next(iter(policies.values())).config.encoder.image_size
    pool = random_episodes(max(prompt_demos), demo_len, size, seed)
    rows = bench_models(policies, pool, prompt_demos, steps, peak)
    print(format_table(rows, peak))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n")
    return rows
