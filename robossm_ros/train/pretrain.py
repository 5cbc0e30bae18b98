"""`robossm train --stage encoder`: frame-level pre-training of the observation encoder on object positions.

A policy grasps what its camera features can place. This stage trains the observation encoder alone
(both camera CNNs, the proprio MLP and the fuse MLP: every weight before the backbone) to regress every
object's world position (``/object_poses`` in the demo bags, via the cache's ``object_pos``) from one
frame: the two camera images and the proprio of that step. Frames are independent samples, so batches
are large and a step is cheap; no backbone, no action head and no prompt take part. The regression head
is the sequence stage's auxiliary one (robossm_ros/train/auxiliary.py; ``object_targets``: each named
object's position, or the positions as an unordered set), kept beside the checkpoint for resuming only.

The checkpoint is a whole policy of the run's model and size (its backbone and action head untrained)
whose encoder the policy stage takes: ``--encoder frozen --encoder-from RUN/last`` for the camera CNNs,
``--init-from RUN/last`` for the whole encoder. With ``--encoder frozen --encoder-from CKPT`` this stage
fits only the proprio and fuse MLPs and the head on fixed camera CNNs: a probe of how well another
checkpoint's camera features localise objects, measured the same way.

Validation reports the error on every frame of the held-out demos (``val_demos`` per task):
``val_obj_l1_cm``, the mean absolute error per coordinate (the unit of the sequence stage's
``aux_l1_cm``), and ``val_obj_dist_cm``, the mean Euclidean distance between predicted and true
positions, over the objects each frame's scene holds.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from robossm_ros.data.episode import CAMERAS
from robossm_ros.models.checkpoint import load_policy, save_policy
from robossm_ros.train.auxiliary import AUX_FILE, object_head
from robossm_ros.train.cache import build_cache
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import Augment
from robossm_ros.train.factory import untrained_policy
from robossm_ros.train.state import append_log_row, load_train_state, replace_checkpoint, save_train_state
from robossm_ros.train.trainer import (cosine_lr, freeze_cameras, init_policy_from, recorded_config,
                                       run_episodes, trainable_parameters)

VAL_CHUNK = 512  # held-out frames per validation forward


class FrameSet:
    """Every frame of some cache episodes as independent samples: (episode, step) pairs.

    Args:
        cache: the demo cache (must record object poses).
        episodes: cache episode indices whose frames are the samples.
        augment: per-frame augmentation (colour jitter and masks drawn per frame), or None.
    """

    def __init__(self, cache, episodes: list[int], augment: Augment | None = None):
        self.cache, self.augment = cache, augment
        starts = [cache.episodes[i].start for i in episodes]
        lengths = [cache.episodes[i].length for i in episodes]
        self.rows = (np.concatenate([np.arange(s, s + n) for s, n in zip(starts, lengths)])
                     if episodes else np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, idx: np.ndarray, rng: np.random.Generator | None = None) -> dict[str, torch.Tensor]:
        """Frames ``idx`` (positions in this set) as a (B, 1, ...) batch for the encoder."""
        rows = np.sort(self.rows[np.asarray(idx)])  # sorted: sequential reads of the memory maps
        out: dict[str, torch.Tensor] = {}
        for cam in CAMERAS:
            frames = np.array(self.cache.arrays[cam][rows])  # (B, H, W, 3) uint8, own copy
            if self.augment is not None and rng is not None:
                for b in range(len(frames)):
                    frames[b] = self.augment(frames[b:b + 1], rng)[0]
            out[cam] = torch.from_numpy(frames).unsqueeze(1)
        out["proprio"] = torch.from_numpy(np.asarray(self.cache.arrays["proprio"][rows], np.float32)).unsqueeze(1)
        out["object_pos"] = torch.from_numpy(np.array(self.cache.object_pos[rows])).unsqueeze(1)
        out["mask"] = torch.ones(len(rows), 1, dtype=torch.bool)
        return out


class EncoderPretrainer:
    """One encoder pre-training run. ``EncoderPretrainer(cfg).run()`` trains (or resumes) and returns the
    final metrics. Uses of ``cfg``: an epoch is one pass over the training frames in batches of
    ``batch_size`` frames; lr, lr_min, weight_decay, betas, grad_clip, augment, val_every, ckpt_every,
    max_batches, threads, seed, encoder/encoder_from (frozen cameras: the probe) and init_from as in
    the policy stage."""

    def __init__(self, cfg: TrainConfig, quiet: bool = False):
        self.cfg, self.quiet = cfg, quiet
        torch.set_num_threads(cfg.threads or os.cpu_count() or 1)
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else self.out.parent / "cache" / f"{cfg.image_size}px"
        self.cache = build_cache(cfg.bags, cache_dir, cfg.image_size, quiet=quiet)
        if self.cache.object_pos is None:
            raise ValueError(f"stage encoder: no bag under {cfg.bags} records object poses (/object_poses); "
                             "regenerate the demos with robossm demos generate")
        self.train_eps, self.val_eps, self.renderer, self.stats = run_episodes(self.cache, cfg)
        torch.manual_seed(cfg.seed)
        self.device = torch.device(cfg.device)
        self.policy = untrained_policy(cfg).to(self.device)
        if cfg.init_from:
            init_policy_from(self.policy, cfg.init_from)
        self.policy.set_normalization(self.stats)
        for p in self.policy.parameters():  # only the encoder trains here
            p.requires_grad_(False)
        for p in self.policy.encoder.parameters():
            p.requires_grad_(True)
        if cfg.encoder == "frozen":
            freeze_cameras(self.policy, cfg.encoder_from)
        self.head = object_head(cfg.object_targets, self.policy.config.d_model, self.cache, self.train_eps,
                                1.0).to(self.device)
        self.train_set = FrameSet(self.cache, self.train_eps, Augment() if cfg.augment else None)
        self.val_set = FrameSet(self.cache, self.val_eps)
        if not len(self.train_set):
            raise ValueError(f"stage encoder: no training frames in {cfg.bags} "
                             f"for tasks {cfg.tasks or self.cache.tasks}")
        self.params = trainable_parameters(self.policy) + list(self.head.parameters())
        self.opt = torch.optim.AdamW(self.params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
        per_epoch = math.ceil(len(self.train_set) / cfg.batch_size)
        self.steps_per_epoch = min(per_epoch, cfg.max_batches) if cfg.max_batches else per_epoch
        self.total_steps = self.steps_per_epoch * cfg.epochs
        self.epoch, self.step = 0, 0

    def _embed(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        b = {k: v.to(self.device) for k, v in batch.items()}
        return self.policy.embed(b), b

    def train_step(self, idx: np.ndarray, lr: float, rng: np.random.Generator) -> dict:
        for g in self.opt.param_groups:
            g["lr"] = lr
        self.policy.encoder.train()
        h, batch = self._embed(self.train_set.batch(idx, rng))
        loss, metrics = self.head(h, batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip > 0:
            metrics["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip))
        self.opt.step()
        metrics["loss"] = float(loss.detach())
        return metrics

    @torch.no_grad()
    def validate(self) -> dict:
        """Held-out error in cm: mean absolute per coordinate and mean Euclidean distance per object."""
        if not len(self.val_set):
            return {"val_obj_l1_cm": float("nan"), "val_obj_dist_cm": float("nan")}
        abs_sum = dist_sum = 0.0
        count = 0
        for j in range(0, len(self.val_set), VAL_CHUNK):
            h, batch = self._embed(self.val_set.batch(np.arange(j, min(j + VAL_CHUNK, len(self.val_set)))))
            target = batch["object_pos"]
            valid = torch.isfinite(target).all(-1)
            pred = self.head.positions(h, torch.nan_to_num(target), valid)
            err = (pred - torch.nan_to_num(target))[valid]  # (n, 3) m
            abs_sum += float(err.abs().sum())
            dist_sum += float(err.norm(dim=-1).sum())
            count += int(valid.sum())
        n = max(1, count)
        return {"val_obj_l1_cm": abs_sum / (3 * n) * 100, "val_obj_dist_cm": dist_sum / n * 100}

    # ----------------------------------------------------------------------------------------- io
    def _resume(self) -> None:
        last = self.out / "last"
        if not (last / "optimizer.json").is_file():
            return
        meta = load_train_state(last / "optimizer", self.opt)
        self.policy.load_state_dict(load_policy(last, device=self.device).state_dict())
        self.head.load_state_dict(load_file(str(last / AUX_FILE), device=str(self.device)))
        self.epoch, self.step = meta["epoch"], meta["step"]
        if not self.quiet:
            print(f"[train] resumed {self.out} at epoch {self.epoch}, step {self.step}", flush=True)

    def _save(self, metrics: dict) -> None:
        extra = {"train_config": recorded_config(self.cfg) | self.renderer,
                 "stage": "encoder", "epoch": self.epoch, "step": self.step, "metrics": metrics,
                 "train_tasks": sorted({self.cache.episodes[i].task for i in self.train_eps}),
                 "cache_fingerprint": self.cache.fingerprint}

        def write(tmp: Path) -> None:
            save_policy(self.policy, tmp, extra=extra)
            save_train_state(tmp / "optimizer", self.opt, {"epoch": self.epoch, "step": self.step})
            save_file({k: v.detach().cpu().contiguous() for k, v in self.head.state_dict().items()},
                      str(tmp / AUX_FILE))

        replace_checkpoint(self.out, write)

    def run(self) -> dict:
        cfg = self.cfg
        (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=1))
        self._resume()
        metrics: dict = {}
        bar = tqdm(total=self.total_steps, initial=self.step, desc="train encoder", unit="step",
                   disable=self.quiet)
        while self.epoch < cfg.epochs:
            order = np.random.default_rng([cfg.seed, self.epoch, 11]).permutation(len(self.train_set))
            t0, losses, cms = time.perf_counter(), [], []
            for b in range(self.steps_per_epoch):
                idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
                lr = cosine_lr(self.step, self.total_steps, cfg.lr, cfg.lr_min)
                m = self.train_step(idx, lr, np.random.default_rng([cfg.seed, self.epoch, b, 13]))
                self.step += 1
                losses.append(m["loss"])
                cms.append(m["aux_l1_cm"])
                bar.update(1)
                bar.set_postfix(cm=f"{cms[-1]:.2f}", lr=f"{lr:.2e}")
            self.epoch += 1
            metrics = {"epoch": self.epoch, "step": self.step, "train_loss": float(np.mean(losses)),
                       "train_obj_l1_cm": float(np.mean(cms)), "lr": lr,
                       "epoch_s": round(time.perf_counter() - t0, 2)}
            if self.epoch % cfg.val_every == 0 or self.epoch == cfg.epochs:
                metrics |= self.validate()
            append_log_row(self.out / "log.csv", metrics)
            if self.epoch % cfg.ckpt_every == 0 or self.epoch == cfg.epochs:
                self._save(metrics)
        bar.close()
        return metrics
