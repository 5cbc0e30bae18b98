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
