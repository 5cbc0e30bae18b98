"""``robossm bench train``: one optimiser step of the real trainer, timed and split into its parts.

For each model (RoboSSM, ICRT) and size (``cpu``: d_model 256 at 64 px, the configuration of
``results/libero_object_training/``; ``paper``: d_model 512 at 128 px), two paths run side by side in
one process, so a speed-up is a ratio measured under the same conditions:

- ``baseline``: the training path before the fused scan: end to end (both camera CNNs forward and
  backward on every frame of every sample) with the eager blockwise Longhorn scan;
- ``fast``: frozen camera CNNs whose per-frame features come from the feature cache
  (:mod:`robossm_ros.train.features`) and the fused Longhorn scan. With ``end_to_end_fused`` the same
  step end to end with the fused scan is measured too (``end_to_end_fused_step_s``).

``step_s`` is the median wall time of ``Trainer.train_step`` (sampling and augmentation, forward, loss,
backward, gradient clipping, AdamW) on the same batches; the parts are timed separately on the same
batches: data (sampling + augmentation + collate), encoder forward+backward, backbone forward+backward
(with the scan of all layers alone on its own line), head + loss forward+backward, and the optimiser.
Data are real bags (``--bags``) or synthetic demos written as real bags (the default), read through the
real training cache, dataset and augmentation.
"""
from __future__ import annotations

import dataclasses
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.cli import synthetic_episode
from robossm_ros.data.episode import IMAGE_SIZE
from robossm_ros.models.checkpoint import save_policy
from robossm_ros.models.longhorn import fused_available, longhorn_core
from robossm_ros.models.policy_encoding import embed_batch
from robossm_ros.models.policy_loss import action_loss
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import collate
from robossm_ros.train.trainer import Trainer, trainable_parameters

PRESET_IMAGE_SIZE = {"cpu": IMAGE_SIZE, "paper": 128, "tiny": 32}  # per size preset; tiny: tests only


def synthetic_bags(root: Path, image_size: int, demo_len: int, tasks: int = 2, demos: int = 4) -> Path:
    """``tasks`` x ``demos`` synthetic demonstrations of ``demo_len`` steps written as bags under ``root``."""
    for t in range(tasks):
        for d in range(demos):
            ep = synthetic_episode(steps=demo_len, image_size=image_size, seed=100 * t + d, noise=3.0)
            ep.info = dataclasses.replace(ep.info, suite="bench", task=f"task_{t}", init_state_index=d)
            write_episode(root / f"task_{t}" / f"demo_{d:03d}", ep)
    return root


def _median_time(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _scan_fwd_bwd(policy, B: int, T: int, reps: int) -> float | None:
    """Forward+backward of the Longhorn scan of every layer alone, at the batch's shape."""
    backbone = policy.backbone
    if not hasattr(backbone, "scan_options"):
        return None
    cfg = policy.config
    d, m = cfg.d_model * cfg.expand, cfg.d_state
    g = torch.Generator().manual_seed(0)

    def leaf(*shape, scale=1.0):
        return (torch.randn(*shape, generator=g) * scale).requires_grad_()

    x, beta, z = leaf(B, T, d), leaf(B, T, d), leaf(B, T, d)
    k, q = leaf(B, T, m, scale=0.3), leaf(B, T, m, scale=0.3)
    D, s0 = torch.ones(d), torch.zeros(B, d, m)

    def once():
        for _ in range(cfg.n_layer):
            y, _ = longhorn_core(x, k, q, torch.sigmoid(beta), z, D, s0, 1.0, backbone.scan_options)
            y.sum().backward()
    if backbone.scan_options.scan == "fused":
        once()  # first call: the kernels load from numba's on-disk cache
    return _median_time(once, reps)


def _parts(trainer: Trainer, ks: list[int], reps: int) -> dict:
    """Median times of the step's parts on global batch ``ks`` (one process)."""
    policy, ds = trainer.policy, trainer.train_set
    batch = collate([ds[int(k)] for k in ks])
    out = {"data_s": _median_time(lambda: collate([ds[int(k)] for k in ks]), reps)}
    timed: dict = {}

    def enc_fwd_bwd():
        h = embed_batch(policy.encoder, policy.normalizer, batch)
        h.backward(torch.ones_like(h))
        timed["h"] = h.detach()

    out["encoder_fwd_bwd_s"] = _median_time(enc_fwd_bwd, reps)
    hd = timed["h"].requires_grad_()

    def backbone():
        f, _ = policy.backbone(hd, None, 1.0, return_state=False)
        f.backward(torch.ones_like(f))
        timed["feats"] = f.detach()

    out["backbone_fwd_bwd_s"] = _median_time(backbone, reps)
    feats = timed["feats"]
    B, T = batch["proprio"].shape[:2]
    out["scan_fwd_bwd_s"] = _scan_fwd_bwd(policy, B, T, reps)
    fd = feats.requires_grad_()

    def head():
        target = policy.normalizer.actions(batch["actions"])
        action_loss(policy.head(fd), target, batch["mask"], policy.config.loss)[0].backward()

    out["head_loss_s"] = _median_time(head, reps)

    def opt():
        torch.nn.utils.clip_grad_norm_(trainable_parameters(policy), trainer.cfg.grad_clip)
        trainer.opt.step()

    out["optimizer_s"] = _median_time(opt, reps)
    policy.zero_grad(set_to_none=True)
    return out


def _trainer(bags: Path, work: Path, model: str, size: str, encoder: str, scan: str, threads: int,
             prompt_demos: int, encoder_from: str, copies: int) -> Trainer:
    cfg = TrainConfig(bags=[str(bags)], out=str(work / f"{model}_{size}_{encoder}_{scan}"), model=model, size=size,
                      image_size=PRESET_IMAGE_SIZE[size], prompt_demos=prompt_demos, val_demos=0, epochs=1,
                      batch_size=4, threads=threads, cache_dir=str(work / f"cache_{size}"), encoder=encoder,
                      encoder_from=encoder_from, feature_copies=copies)
    t = Trainer(cfg, quiet=True)
    if hasattr(t.policy.backbone, "set_runtime"):
        t.policy.backbone.set_runtime(scan=scan, compile=False)
    return t


def _step_time(trainer: Trainer, batches: list[list[int]], reps: int, warm: bool = True) -> float:
    """Median of ``reps`` steps; with ``warm`` one more step first (allocator, kernels) is not counted."""
    times = []
    for r in range(reps + int(warm)):
        ks = batches[r % len(batches)]
        t0 = time.perf_counter()
        trainer.train_step(ks, 1e-4)
        if r or not warm:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(models=("robossm", "icrt"), configs=("cpu", "paper"), threads: int = 2, reps: int = 3,
        baseline_reps: int = 1, demo_len: int = 192, prompt_demos: int = 2, bags: str | None = None,
        json_path: str | None = None, copies: int = 2, end_to_end_fused: bool = False) -> list[dict]:
    """Measure and print; returns the rows (also written to ``json_path`` as a JSON list)."""
    torch.set_num_threads(threads)
    fused = "fused" if fused_available() else "blockwise"
    rows = []
    with tempfile.TemporaryDirectory(prefix="robossm-bench-train-") as tmp:
        work = Path(tmp)
        print(f"robossm bench train: {threads} thread(s), batch 4, {prompt_demos} prompt demos + 1 query of "
              f"{demo_len} steps (T = {(prompt_demos + 1) * demo_len}), fast scan = {fused}", flush=True)
        hdr = (f"{'model':8s} {'config':6s} {'path':9s} {'thr':>3s} {'step_s':>7s} | {'data':>6s} {'enc':>6s} "
               f"{'backbone':>8s} {'(scan)':>7s} {'head':>6s} {'optim':>6s} | {'e2e+fused':>9s}")
        print(hdr)
        for size in configs:
            src = Path(bags) if bags else synthetic_bags(work / f"bags_{size}", PRESET_IMAGE_SIZE[size], demo_len)
            for model in models:
                base = _trainer(src, work, model, size, "end_to_end", "blockwise", threads, prompt_demos, "", 0)
                torch.manual_seed(0)
                batches = [list(map(int, base.train_set.order()[i * 4:(i + 1) * 4])) for i in range(2)]
                # the fast path's frozen cameras are the baseline's (as if taken from its checkpoint)
                ckpt = work / f"{model}_{size}_src"
                save_policy(base.policy, ckpt)
                fast = _trainer(src, work, model, size, "frozen", fused, threads, prompt_demos, str(ckpt), copies)
                e2e = (_trainer(src, work, model, size, "end_to_end", fused, threads, prompt_demos, "", 0)
                       if end_to_end_fused else None)
                for path, t, n in (("baseline", base, baseline_reps), ("fast", fast, reps)):
                    parts = _parts(t, batches[0], n)  # first: it also warms the path up for the step timing
                    row = {"model": model, "config": size, "path": path, "threads": threads,
                           "step_s": _step_time(t, batches, n, warm=path == "fast"), **parts,
                           "batch": 4, "T": (prompt_demos + 1) * demo_len,
                           "scan": t.policy.backbone.scan_options.scan if hasattr(t.policy.backbone, "scan_options")
                           else None, "encoder": t.cfg.encoder}
                    if path == "fast" and e2e is not None:
                        row["end_to_end_fused_step_s"] = _step_time(e2e, batches, baseline_reps)
                    rows.append(row)
                    sc = row["scan_fwd_bwd_s"]
                    print(f"{model:8s} {size:6s} {path:9s} {threads:3d} {row['step_s']:7.3f} | {row['data_s']:6.3f} "
                          f"{row['encoder_fwd_bwd_s']:6.3f} {row['backbone_fwd_bwd_s']:8.3f} "
                          f"{'-' if sc is None else f'{sc:.3f}':>7s} {row['head_loss_s']:6.3f} {row['optimizer_s']:6.3f} | "
                          f"{row.get('end_to_end_fused_step_s', float('nan')):9.3f}", flush=True)
                b, f = rows[-2], rows[-1]
                sb, sf = b["scan_fwd_bwd_s"], f["scan_fwd_bwd_s"]
                print(f"  {model} {size}: step {b['step_s'] / f['step_s']:.1f}x faster"
                      + (f", scan fwd+bwd {sb / sf:.1f}x" if sb and sf else "")
                      + (f", end to end with the fused scan {b['step_s'] / f['end_to_end_fused_step_s']:.1f}x"
                         if e2e is not None else "")
                      + f" ({3600 / f['step_s']:.0f} fast steps per hour)", flush=True)
    if json_path:
        Path(json_path).write_text(json.dumps(rows, indent=1))
    return rows
