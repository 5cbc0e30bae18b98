"""`robossm train`: the training loop (single process or torchrun/DDP), resumable.

The loop is deliberately small: sample prompt+query batches from the cache, AdamW with a cosine
schedule, periodic validation on held-out demos of the training tasks, a checkpoint (safetensors
weights + JSON config + optimiser state) every ``ckpt_every`` epochs, a CSV log. An interrupted run
resumes from its last checkpoint: weights, optimiser moments, schedule position and sampling epoch.

DDP: each rank takes every world-th sample of a global batch and the loss is rescaled so that the
all-reduced gradient equals the one-process gradient of the whole batch (the model's loss is a mean
over valid steps, so each rank's loss is weighted by its share of the batch's valid steps).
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
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from tqdm import tqdm

from robossm_ros.data.bag_read import bag_render_detail
from robossm_ros.models.checkpoint import PRETRAINED_PREFIX, load_policy, save_policy
from robossm_ros.models.language import embed_tasks
from robossm_ros.models.normalization import normalization_from_arrays
from robossm_ros.train.auxiliary import AUX_FILE, object_head
from robossm_ros.train.cache import build_cache
from robossm_ros.train.config import TrainConfig
from robossm_ros.train.dataset import Augment, ICILDataset, collate
from robossm_ros.train.factory import untrained_policy
from robossm_ros.train.features import build_feature_cache
from robossm_ros.train.state import append_log_row, load_train_state, replace_checkpoint, save_train_state


def _dist():
    """(rank, world) from torchrun's environment; init gloo/NCCL when world > 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() and os.environ.get("ROBOSSM_NCCL") else "gloo")
    return dist.get_rank(), world


def split_episodes(cache, tasks: list[str], val_demos: int) -> tuple[list[int], list[int]]:
    """Per training task, the last ``val_demos`` demonstrations (bag order) are validation queries; the
    task's policy rollouts (DAgger bags, never prompts) are all training queries."""
    train, val = [], []
    for task in tasks:
        eps = cache.episodes_of(task, prompt=True)
        if not eps:
            raise ValueError(f"training task {task!r} has no demonstrations in the cache "
                             f"(tasks there: {cache.tasks})")
        n_val = min(val_demos, max(0, len(eps) - 2))
        train += eps[:len(eps) - n_val] + cache.episodes_of(task, prompt=False)
        val += eps[len(eps) - n_val:]
    return train, val


def run_episodes(cache, cfg: TrainConfig) -> tuple[list[int], list[int], dict, dict]:
    """A run's data: its training and validation episodes (:func:`split_episodes` over ``cfg.tasks``, or every
    task of the cache), the simulator renderers that made their images (bag metadata: ``{"render_detail":
    [...], "render_revision": [...]}``, "" = not recorded, no revision = fast's first) and
    the normalisation statistics, from the training episodes only (std floored: a constant axis would
    divide by zero)."""
    train, val = split_episodes(cache, cfg.tasks or cache.tasks, cfg.val_demos)
    renderers = {bag_render_detail(cache.episodes[i].bag) for i in train + val}
    renderer = {"render_detail": sorted({d for d, _ in renderers}),
                "render_revision": sorted({r for _, r in renderers if r is not None})}
    stats = normalization_from_arrays([cache.frames(i)["proprio"] for i in train],
                                      [cache.frames(i)["actions"] for i in train],
                                      sources=[cache.episodes[i].bag for i in train])
    return train, val, renderer, stats


def trainable_parameters(policy) -> list:
    return [p for p in policy.parameters() if p.requires_grad]


def freeze_cameras(policy, source: str = "") -> None:
    """Fix the camera CNNs (optionally loaded from checkpoint ``source``) for frozen-encoder training.

    Raises:
        ValueError: the source checkpoint's cameras do not fit this policy (names the checkpoint).
    """
    if source:
        loaded = load_policy(source)
        theirs, ours = loaded.config.encoder, policy.config.encoder
        fields = ("image_size", "cnn_width", "camera_feat", "keypoints")
        diff = {f: (getattr(theirs, f), getattr(ours, f)) for f in fields if getattr(theirs, f) != getattr(ours, f)}
        if diff:
            raise ValueError(f"{source}: its camera CNNs do not fit this model: "
                             + ", ".join(f"encoder.{f} {a} (checkpoint) vs {b} (this run)" for f, (a, b) in diff.items()))
        policy.encoder.cameras.load_state_dict(loaded.encoder.cameras.state_dict())
    for p in policy.encoder.cameras.parameters():
        p.requires_grad_(False)


def init_policy_from(policy, source: str) -> None:
    """Load every weight of checkpoint ``source`` into ``policy`` (a run that continues another one).

    Raises:
        ValueError: the checkpoint is another model type or its weights do not fit (names the checkpoint).
    """
    loaded = load_policy(source)
    theirs, ours = loaded.model_type, policy.model_type
    if theirs != ours:
        raise ValueError(f"{source}: a {theirs} checkpoint cannot start a {ours} run")
    try:
        policy.load_state_dict(loaded.state_dict())
    except RuntimeError as exc:  # shapes differ: another size preset, camera set or image size
        first = str(exc).strip().splitlines()
        raise ValueError(f"{source}: its weights do not fit this model ({first[1].strip() if len(first) > 1 else first[0]})") from None


def recorded_config(cfg: TrainConfig) -> dict:
    """The training config as its checkpoints record it: every path relative to the run directory
    (``out``, recorded as "."), so that a checkpoint copied elsewhere names no directory of the machine
    it was trained on."""
    out = Path(cfg.out).resolve()

    def relative(path: str) -> str:
        if not path or path.startswith(PRETRAINED_PREFIX):
            return path
        return os.path.relpath(Path(path).resolve(), out)

    return asdict(cfg) | {"out": ".", "bags": [relative(b) for b in cfg.bags],
                          "cache_dir": relative(cfg.cache_dir), "encoder_from": relative(cfg.encoder_from),
                          "init_from": relative(cfg.init_from)}


def cosine_lr(step: int, total: int, lr: float, lr_min: float) -> float:
    return lr_min + 0.5 * (lr - lr_min) * (1 + math.cos(math.pi * min(step, total) / max(1, total)))


def _to(batch: dict, device) -> dict:
    return {k: v.to(device) for k, v in batch.items()}


class Trainer:
    """One training run. ``Trainer(cfg).run()`` trains (or resumes) and returns the final metrics."""

    def __init__(self, cfg: TrainConfig, policy_factory=None, language_fn=None, quiet: bool = False):
        self.cfg, self.quiet = cfg, quiet
        self.rank, self.world = _dist()
        if cfg.batch_size % self.world:
            raise ValueError(f"batch_size={cfg.batch_size} must be divisible by the DDP world size {self.world}")
        torch.set_num_threads(cfg.threads or os.cpu_count() or 1)
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else self.out.parent / "cache" / f"{cfg.image_size}px"
        if self.rank == 0:
            self.cache = build_cache(cfg.bags, cache_dir, cfg.image_size, quiet=quiet)
        if self.world > 1:
            dist.barrier()
        if self.rank != 0:
            self.cache = build_cache(cfg.bags, cache_dir, cfg.image_size, quiet=True)
        self.train_eps, self.val_eps, self.renderer, self.stats = run_episodes(self.cache, cfg)
        language = None
        if cfg.language:
            language_fn = language_fn or embed_tasks
            language = language_fn({self.cache.episodes[i].task: self.cache.episodes[i].language
                                    for i in self.train_eps + self.val_eps})
        aug = Augment() if cfg.augment else None
        torch.manual_seed(cfg.seed)
        self.device = torch.device(cfg.device)
        make = policy_factory or untrained_policy
        self.policy = make(cfg).to(self.device)
        if cfg.init_from:
            init_policy_from(self.policy, cfg.init_from)
        self.policy.set_normalization(self.stats)
        self.features = None
        if cfg.encoder == "frozen":
            freeze_cameras(self.policy, cfg.encoder_from)
            self.features = self._feature_cache(cache_dir.parent / "features", aug)
        self.aux = None
        if cfg.aux_objects > 0:
            if self.cache.object_pos is None:
                raise ValueError(f"aux_objects={cfg.aux_objects}: no bag under {cfg.bags} records object poses "
                                 "(/object_poses); regenerate the demos with robossm demos generate")
            self.aux = object_head(cfg.object_targets, self.policy.config.d_model, self.cache, self.train_eps,
                                   cfg.aux_objects).to(self.device)
        self.train_set = ICILDataset(self.cache, self.train_eps, cfg.prompt_demos, augment=aug,
                                     language=language, seed=cfg.seed, features=self.features,
                                     objects=self.aux is not None, gripper_lead=cfg.gripper_lead,
                                     prompt_demos_max=cfg.prompt_demos_max)
        self.val_set = (ICILDataset(self.cache, self.train_eps + self.val_eps, cfg.prompt_demos,
                                    query_episodes=self.val_eps, language=language, seed=cfg.seed + 1,
                                    features=self.features, gripper_lead=cfg.gripper_lead)
                        if self.val_eps else None)
        self.model = self.policy
        if self.world > 1:
            self.model = torch.nn.parallel.DistributedDataParallel(self.policy)
        # what the optimiser steps and the gradient clip sees: the policy's trainable weights, then the head's
        self.params = trainable_parameters(self.policy) + (list(self.aux.parameters()) if self.aux is not None else [])
        self.opt = torch.optim.AdamW(self.params, lr=cfg.lr, betas=cfg.betas, weight_decay=cfg.weight_decay)
        per_epoch = math.ceil(len(self.train_set) / cfg.batch_size)
        self.steps_per_epoch = min(per_epoch, cfg.max_batches) if cfg.max_batches else per_epoch
        self.total_steps = self.steps_per_epoch * cfg.epochs
        self.epoch, self.step = 0, 0

    def _feature_cache(self, root: Path, aug):
        """The frozen cameras' features of every cached frame (rank 0 builds, the others wait and open)."""
        def build(quiet: bool):
            return build_feature_cache(self.cache, self.policy.encoder.cameras, root,
                                       copies=self.cfg.feature_copies if aug else 0, augment=aug,
                                       seed=self.cfg.seed, quiet=quiet)

        features = build(self.quiet) if self.rank == 0 else None
        if self.world > 1:
            dist.barrier()
        return features if features is not None else build(True)

    # ----------------------------------------------------------------------------------------- io
    def _resume(self) -> None:
        last = self.out / "last"
        if not (last / "optimizer.json").is_file() and (self.out / "last.old" / "optimizer.json").is_file():
            last = self.out / "last.old"  # interrupted between the two renames of _save
        if not (last / "optimizer.json").is_file():
            return
        meta = load_train_state(last / "optimizer", self.opt)
        saved = load_policy(last, device=self.device)
        self.policy.load_state_dict(saved.state_dict())
        if self.aux is not None:
            self.aux.load_state_dict(load_file(str(last / AUX_FILE), device=str(self.device)))
        self.epoch, self.step = meta["epoch"], meta["step"]
        if not self.quiet and self.rank == 0:
            print(f"[train] resumed {self.out} at epoch {self.epoch}, step {self.step}", flush=True)

    def _save(self, metrics: dict) -> None:
        """Write the checkpoint (weights, config, optimiser) to last.tmp, then swap it in for last."""
        if self.rank != 0:
            return
        extra = {"train_config": recorded_config(self.cfg) | self.renderer,
                 "train_prompt_demos": self.cfg.prompt_demos,
                 "train_prompt_demos_max": self.cfg.prompt_demos_max or self.cfg.prompt_demos,
                 "epoch": self.epoch, "step": self.step, "metrics": metrics,
                 "train_tasks": sorted({self.cache.episodes[i].task for i in self.train_eps}),
                 "cache_fingerprint": self.cache.fingerprint,
                 "feature_cache": self.features.key if self.features is not None else None}

        def write(tmp: Path) -> None:
            save_policy(self.policy, tmp, extra=extra)
            save_train_state(tmp / "optimizer", self.opt, {"epoch": self.epoch, "step": self.step})
            if self.aux is not None:  # the run's, not the policy's: kept for resuming only
                save_file({k: v.detach().cpu().contiguous() for k, v in self.aux.state_dict().items()},
                          str(tmp / AUX_FILE))

        replace_checkpoint(self.out, write)

    def _log(self, row: dict) -> None:
        if self.rank == 0:
            append_log_row(self.out / "log.csv", row)

    # --------------------------------------------------------------------------------------- loop
    def _global_batches(self):
        order = self.train_set.order()
        B = self.cfg.batch_size
        for b in range(self.steps_per_epoch):
            yield order[b * B:(b + 1) * B]

    def _loss_on(self, ks: list[int], dataset) -> tuple[torch.Tensor, dict]:
        """Loss on this rank's share of a global batch, weighted so DDP's mean is the global loss."""
        local = ks[self.rank::self.world]
        batch = collate([dataset[int(k)] for k in local])
        n_local = batch["mask"].sum()
        loss, metrics = self.model(_to(batch, self.device), aux=self.aux)
        metrics["global_loss"] = float(loss.detach())
        if self.world > 1:
            n_global = n_local.clone().float()
            dist.all_reduce(n_global)
            loss = loss * (n_local.float() * self.world / n_global).to(loss.device)
            total = loss.detach().clone() / self.world  # the loss of the whole global batch
            dist.all_reduce(total)
            metrics["global_loss"] = float(total)
        return loss, metrics

    def train_step(self, ks: list[int], lr: float) -> dict:
        """One optimiser step on the global batch of training samples ``ks`` at learning rate ``lr``."""
        for g in self.opt.param_groups:
            g["lr"] = lr
        loss, step_metrics = self._loss_on(ks, self.train_set)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.aux is not None and self.world > 1:  # DDP syncs the policy's gradients, not the head's
            for p in self.aux.parameters():
                dist.all_reduce(p.grad)
                p.grad /= self.world
        if self.cfg.grad_clip > 0:  # after DDP's all-reduce: every rank clips the same global gradient
            step_metrics["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(
                self.params, self.cfg.grad_clip))
        self.opt.step()
        return step_metrics

    @torch.no_grad()
    def validate(self) -> float:
        if self.val_set is None:
            return float("nan")
        total, count = 0.0, 0
        for k in range(len(self.val_set)):
            batch = collate([self.val_set[k]])
            loss, _ = self.policy(_to(batch, self.device))
            n = int(batch["mask"].sum())
            total, count = total + float(loss) * n, count + n
        return total / max(1, count)

    def run(self) -> dict:
        cfg = self.cfg
        if self.rank == 0:
            (self.out / "config.json").write_text(json.dumps(asdict(cfg), indent=1))
        self._resume()
        metrics: dict = {}
        bar = tqdm(total=self.total_steps, initial=self.step, desc=f"train {cfg.model}", unit="step",
                   disable=self.quiet or self.rank != 0)
        while self.epoch < cfg.epochs:
            self.train_set.set_epoch(self.epoch)
            t0, losses, aux_cm = time.perf_counter(), [], []
            for ks in self._global_batches():
                lr = cosine_lr(self.step, self.total_steps, cfg.lr, cfg.lr_min)
                step_metrics = self.train_step(list(ks), lr)
                self.step += 1
                losses.append(step_metrics["global_loss"])
                if "aux_l1_cm" in step_metrics:
                    aux_cm.append(step_metrics["aux_l1_cm"])
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.4f}", lr=f"{lr:.2e}")
            self.epoch += 1
            metrics = {"epoch": self.epoch, "step": self.step, "train_loss": float(np.mean(losses)),
                       "lr": lr, "epoch_s": round(time.perf_counter() - t0, 2)}
            if aux_cm:  # train_loss then includes the weighted auxiliary term; val_loss never does
                metrics["aux_l1_cm"] = float(np.mean(aux_cm))
            if self.epoch % cfg.val_every == 0 or self.epoch == cfg.epochs:
                metrics["val_loss"] = self.validate() if self.rank == 0 else float("nan")
            self._log(metrics)
            if self.epoch % cfg.ckpt_every == 0 or self.epoch == cfg.epochs:
                self._save(metrics)
        bar.close()
        return metrics
