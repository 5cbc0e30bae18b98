"""Normalisation of proprio and actions: the statistics (computed once, from the training episodes) and
the module that applies them inside a policy, so they travel with its weights."""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import nn

from robossm_ros.data.episode import ACTION_DIM, PROPRIO_DIM, Episode

STD_FLOOR = 1e-2
"""Smallest std used for normalisation: a dimension constant in the data (e.g. an action axis an expert never
uses) maps to 0 instead of blowing up."""
MIN_STD = 1e-6
"""Smallest std :meth:`Normalizer.set` accepts (statistics from a checkpoint file may hold anything). Below it
dividing by the std overflows: a std of 1e-40 (a float32 denormal) makes every action error NaN. Statistics
computed here are floored at STD_FLOOR; the shipped checkpoints' smallest std is 0.009."""


class Normalizer(nn.Module):
    """Proprio and action mean/std as buffers, so they travel with the weights; raw values in and out."""

    def __init__(self):
        super().__init__()
        for name, dim in (("proprio", PROPRIO_DIM), ("actions", ACTION_DIM)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        self.is_set = False

    def set(self, stats: Mapping) -> None:
        """Args: stats {"proprio": {"mean": (9,), "std": (9,)}, "actions": {"mean": (7,), "std": (7,)}}.
        Raises: ValueError naming the entry that is missing, mis-shaped, non-finite or has a std below MIN_STD."""
        for name, dim in (("proprio", PROPRIO_DIM), ("actions", ACTION_DIM)):
            if not isinstance(stats, Mapping) or not isinstance(stats.get(name), Mapping):
                raise ValueError(f"normalization stats: missing entry {name!r} (a dict with 'mean' and 'std')")
            for key in ("mean", "std"):
                if key not in stats[name]:
                    raise ValueError(f"normalization stats: missing {name}.{key}")
                v = np.asarray(stats[name][key], dtype=np.float64)
                if v.shape != (dim,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"normalization stats: {name}.{key} must be {dim} finite numbers, "
                                     f"got shape {v.shape}")
                if key == "std" and np.any(v < MIN_STD):
                    raise ValueError(f"normalization stats: {name}.std must be >= {MIN_STD:g} (MIN_STD), got "
                                     f"{v.tolist()}")
                buf = getattr(self, f"{name}_{key}")
                buf.copy_(torch.as_tensor(v, dtype=buf.dtype))
        self.is_set = True

    def stats(self) -> dict:
        return {name: {key: getattr(self, f"{name}_{key}").double().tolist() for key in ("mean", "std")}
                for name in ("proprio", "actions")}

    def proprio(self, p: torch.Tensor) -> torch.Tensor:
        return (p.to(self.proprio_mean.dtype) - self.proprio_mean) / self.proprio_std

    def actions(self, a: torch.Tensor) -> torch.Tensor:
        return (a.to(self.actions_mean.dtype) - self.actions_mean) / self.actions_std

    def unnormalize_actions(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.actions_std + self.actions_mean


def normalization_from_arrays(proprio: Sequence[np.ndarray], actions: Sequence[np.ndarray],
                              sources: Sequence[str] | None = None) -> dict:
    """Mean/std over every row of the given proprio and action arrays, in the format :meth:`Normalizer.set`
    takes; std floored at STD_FLOOR (a constant axis, e.g. a gripper that never moves, would otherwise
    divide by zero).

    Args:
        proprio, actions: per episode, a (T, 9) and a (T, 7) array.
        sources: per episode, what an error names (e.g. its bag); default "normalization: episode i".

    Raises:
        ValueError: no arrays, or a non-finite value (naming the episode's source and the stream).
    """
    if not len(proprio) or not len(actions):
        raise ValueError("normalization: no episodes given")
    out = {}
    for name, arrs in (("proprio", proprio), ("actions", actions)):
        arrs = [np.asarray(x, dtype=np.float64) for x in arrs]
        for i, a in enumerate(arrs):
            if not np.all(np.isfinite(a)):
                where = sources[i] if sources is not None else f"normalization: episode {i}"
                raise ValueError(f"{where}: {name} contains NaN or inf")
        a = np.concatenate(arrs, axis=0)
        out[name] = {"mean": a.mean(0).tolist(), "std": np.maximum(a.std(0), STD_FLOOR).tolist()}
    return out


def compute_normalization(episodes: Sequence[Episode]) -> dict:
    """Normalisation statistics over every step of ``episodes`` (use training tasks only); see
    :func:`normalization_from_arrays`."""
    return normalization_from_arrays([e.proprio for e in episodes], [e.actions for e in episodes])
