"""The training loss of every policy: L1 or MSE between predicted and recorded actions, both normalised,
over the valid (unpadded) steps of a batch."""
from __future__ import annotations

import torch

from robossm_ros.data.episode import ACTION_DIM

LOSSES = ("l1", "mse")
"""The losses :func:`action_loss` computes (``PolicyConfig.loss``)."""


def action_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                kind: str) -> tuple[torch.Tensor, dict]:
    """The loss on every valid step, averaged over steps and action dimensions.

    Args:
        pred: (B, T, 7) predicted normalised actions, of any float dtype (bfloat16 under autocast): the loss
            is computed in at least float32.
        target: (B, T, 7) recorded actions, normalised.
        mask: (B, T) bool, False = trailing padding (no loss).
        kind: which of LOSSES is the loss returned.

    Returns:
        (loss, metrics): the scalar loss tensor; metrics of floats: loss, l1, mse, and valid_steps (an int).
    """
    pred = pred.to(torch.promote_types(pred.dtype, torch.float32))
    target = target.to(pred.dtype)
    m = mask.unsqueeze(-1).to(pred.dtype)  # (B, T, 1)
    n = m.sum() * ACTION_DIM
    err = pred - target
    l1 = (err.abs() * m).sum() / n
    mse = (err.square() * m).sum() / n
    loss = l1 if kind == "l1" else mse
    metrics = {"loss": float(loss.detach()), "l1": float(l1.detach()), "mse": float(mse.detach()),
               "valid_steps": int(mask.sum())}
    return loss, metrics
