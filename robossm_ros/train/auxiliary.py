"""Training-only auxiliary loss: every object's world position regressed from each frame's embedding.

The task-ambiguous scenes (robossm_ros/sim/scene_tasks.py) hold 6 objects each, and the unseen tasks'
targets appear in training only as distractors. Supervising, on every frame, where each object is
(from ``/object_poses`` in the demo bags, via the cache's ``object_pos``) asks the encoder to localise
every object, the unseen targets included, not only the ones the actions go to. The head reads the
per-frame embedding (cameras + proprio, before the Longhorn/Transformer backbone), belongs to the run,
not to the policy: checkpoints keep it beside the policy's files for resuming, and no policy input or
output changes.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import nn

from robossm_ros.train.cache import DemoCache


AUX_FILE = "aux_objects.safetensors"
SCALE_M = 0.1
"""Positions are regressed in units of 10 cm around each object's mean position."""


def object_centers(cache: DemoCache, episodes: list[int]) -> np.ndarray:
    """(len(cache.objects), 3) mean world position of each object over ``episodes``' frames (0 where an
    object never appears in them)."""
    stack = np.concatenate([cache.object_positions(i) for i in episodes]).astype(np.float64)
    seen = np.isfinite(stack).all(-1)  # (frames, objects)
    total = np.where(seen[..., None], stack, 0.0).sum(0)
    return (total / np.maximum(seen.sum(0), 1)[:, None]).astype(np.float32)


class ObjectPositionHead(nn.Module):
    """Linear map from the per-frame embedding (d_model) to every object's position.

    Args:
        d_model: the policy's embedding width.
        objects: object names (the cache's ``objects``), the order of the output.
        centers: (len(objects), 3) positions subtracted before scaling (:func:`object_centers`).
        weight: factor of this loss in the training loss.
    """

    def __init__(self, d_model: int, objects: tuple[str, ...], centers: np.ndarray, weight: float):
        super().__init__()
        self.objects, self.weight = tuple(objects), float(weight)
        self.proj = nn.Linear(d_model, 3 * len(self.objects))
        self.register_buffer("centers", torch.as_tensor(np.asarray(centers, np.float32)), persistent=False)

    def positions(self, h: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, T, n_objects, 3) predicted position of each object (m, world); ``target``/``valid`` unused."""
        return self.proj(h.float()).view(*h.shape[:2], len(self.objects), 3) * SCALE_M + self.centers

    def forward(self, h: torch.Tensor, batch: Mapping) -> tuple[torch.Tensor, dict]:
        """Weighted L1 (in 10 cm units) over the valid frames and the objects present there.

        Args:
            h: (B, T, d_model) per-frame embedding.
            batch: needs "object_pos" (B, T, n_objects, 3), NaN where absent, and "mask" (B, T).

        Returns:
            (weighted loss, {"aux_l1_cm": mean absolute error in cm}).
        """
        target = batch["object_pos"].to(h.device)
        B, T = h.shape[:2]
        pred = self.proj(h.float()).view(B, T, len(self.objects), 3)
        valid = (batch["mask"].to(h.device)[..., None] & torch.isfinite(target).all(-1)).unsqueeze(-1)
        goal = (torch.nan_to_num(target) - self.centers) / SCALE_M
        n = (valid.sum() * 3).clamp(min=1)
        l1 = ((pred - goal).abs() * valid).sum() / n
        return self.weight * l1, {"aux_l1_cm": float(l1.detach()) * SCALE_M * 100}


def match_sets(pred: np.ndarray, target: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """For each frame, the output slot matched to each present object (least total L1 distance).

    Args:
        pred: (N, K, 3) predicted points; target: (N, n_objects, 3); valid: (N, n_objects) bool, at most K
            per frame.

    Returns:
        (N, n_objects) int slot index per object, -1 where the object is absent.
    """
    out = np.full(valid.shape, -1, np.int64)
    for n in range(len(pred)):
        objs = np.nonzero(valid[n])[0]
        if not len(objs):
            continue
        cost = np.abs(target[n, objs, None, :] - pred[n, None, :, :]).sum(-1)  # (present, K)
        rows, cols = linear_sum_assignment(cost)
        out[n, objs[rows]] = cols
    return out


class ObjectSetHead(nn.Module):
    """Linear map from the per-frame embedding to ``slots`` points: where the frame's objects are, in no order.

    The loss matches the objects a frame holds to the points one to one (least total distance,
    :func:`match_sets`) and takes the L1 error of the matched pairs, so no output stands for a named object:
    the embedding has to say where objects are, not which object is where. A policy reading such features
    can only find its target by place (where the prompt's gripper went), which carries over to objects
    never seen as targets.

    Args:
        d_model: the policy's embedding width.
        slots: points per frame (at least the most objects a frame holds).
        center: (3,) position subtracted before scaling (the mean over every object and frame).
        weight: factor of this loss in the training loss.
    """

    def __init__(self, d_model: int, slots: int, center: np.ndarray, weight: float):
        super().__init__()
        self.slots, self.weight = int(slots), float(weight)
        self.proj = nn.Linear(d_model, 3 * self.slots)
        self.register_buffer("center", torch.as_tensor(np.asarray(center, np.float32)), persistent=False)

    def points(self, h: torch.Tensor) -> torch.Tensor:
        """(B, T, slots, 3) predicted positions (m, world)."""
        return self.proj(h.float()).view(*h.shape[:2], self.slots, 3) * SCALE_M + self.center

    def forward(self, h: torch.Tensor, batch: Mapping) -> tuple[torch.Tensor, dict]:
        """Weighted L1 (in 10 cm units) between each present object and its matched point.

        Args:
            h: (B, T, d_model) per-frame embedding.
            batch: needs "object_pos" (B, T, n_objects, 3), NaN where absent, and "mask" (B, T).

        Returns:
            (weighted loss, {"aux_l1_cm": mean absolute error of the matched pairs in cm}).
        """
        target = batch["object_pos"].to(h.device)
        valid = batch["mask"].to(h.device)[..., None] & torch.isfinite(target).all(-1)
        goal = torch.nan_to_num(target)
        n = (valid.sum() * 3).clamp(min=1)
        l1 = ((self.positions(h, goal, valid) - goal).abs() * valid[..., None]).sum() / n / SCALE_M
        return self.weight * l1, {"aux_l1_cm": float(l1.detach()) * SCALE_M * 100}

    def positions(self, h: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, T, n_objects, 3): for each object present (``valid``), the point matched to it at ``target``
        (:func:`match_sets`); absent objects get slot 0's point."""
        B, T, n_obj = target.shape[:3]
        pred = self.points(h).reshape(B * T, self.slots, 3)
        slot = torch.from_numpy(match_sets(pred.detach().cpu().numpy(), target.reshape(B * T, n_obj, 3).cpu().numpy(),
                                           valid.reshape(B * T, n_obj).cpu().numpy())).to(h.device)
        matched = torch.gather(pred, 1, slot.clamp(min=0)[..., None].expand(-1, -1, 3))
        return matched.view(B, T, n_obj, 3)


def object_head(kind: str, d_model: int, cache: DemoCache, episodes: list[int], weight: float) -> nn.Module:
    """The object-position head of ``TrainConfig.object_targets`` (``named`` or ``set``) for ``cache``."""
    if kind == "named":
        return ObjectPositionHead(d_model, cache.objects, object_centers(cache, episodes), weight)
    if kind == "set":
        stack = np.concatenate([cache.object_positions(i) for i in episodes]).astype(np.float64)
        present = np.isfinite(stack).all(-1)
        slots = max(1, int(present.sum(1).max())) if len(stack) else 1
        center = np.nanmean(stack.reshape(-1, 3), 0) if present.any() else np.zeros(3)
        return ObjectSetHead(d_model, slots, center, weight)
    raise ValueError(f"object_targets={kind!r}: expected named or set")
