"""Warm-up: a policy's first-call costs paid on blank inputs, before a node reports ready.

A fresh process's first prefill takes several times a warm one: the Longhorn kernels compile or load from
numba's disk cache, and the CNN's and the scan's kernels are set up on first use; its first step likewise
(and a ``compile_step`` control step compiles on it). Nothing computed here is kept.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from robossm_ros.data.episode import ACTION_DIM, PROPRIO_DIM, Episode, EpisodeInfo
from robossm_ros.models.policy_config import PolicyConfig
from robossm_ros.models.policy_encoding import PREFILL_ENCODE_CHUNK

if TYPE_CHECKING:  # the policy calls these functions: an import at run time would be circular
    from robossm_ros.models.policy import PolicyState, SequencePolicy

WARM_UP_PREFILL_STEPS = PREFILL_ENCODE_CHUNK + 65
"""The warm-up prompt's length: a full encoder chunk, then a partial one; full and partial scan blocks."""
WARM_UP_CONTROL_STEPS = 3
"""Control steps of the warm-up."""


def blank_language(config: PolicyConfig) -> np.ndarray | None:
    """A zero (language_dim,) embedding for a policy with language; None for one without."""
    return np.zeros(config.encoder.language_dim, dtype=np.float32) if config.use_language else None


def blank_observation(image_size: int) -> dict[str, np.ndarray]:
    """A black (S, S, 3) frame from each camera and a zero proprio, as ``SequencePolicy.step`` takes them."""
    blank = np.zeros((image_size, image_size, 3), dtype=np.uint8)
    return {"agentview": blank, "wrist": blank, "proprio": np.zeros(PROPRIO_DIM)}


def blank_episode(T: int, image_size: int) -> Episode:
    """A demonstration of T black (S, S, 3) frames per camera, zero proprio and zero actions."""
    frames = np.zeros((T, image_size, image_size, 3), dtype=np.uint8)
    return Episode(frames, frames, np.zeros((T, 7)), np.zeros((T, PROPRIO_DIM - 7)), np.zeros((T, ACTION_DIM)),
                   np.arange(T, dtype=np.int64), EpisodeInfo())


def warm_up_step(policy: SequencePolicy, state: PolicyState | None = None,
                 steps: int = WARM_UP_CONTROL_STEPS) -> float:
    """Run ``steps`` control steps of ``policy`` on blank observations, from ``state`` (not modified; None:
    the initial state). Returns the seconds it took."""
    t0 = time.perf_counter()
    obs = blank_observation(policy.config.encoder.image_size)
    s = state if state is not None else policy.initial_state(blank_language(policy.config))
    for _ in range(steps):
        _, s = policy.step(obs, s)
    return time.perf_counter() - t0


def warm_up(policy: SequencePolicy, fused_kernels: Callable[[], bool] | None = None) -> str:
    """Pay every first-call cost of ``policy``: on blank inputs, ``fused_kernels``, one prefill of
    WARM_UP_PREFILL_STEPS (prompted policies) and ``policy.warm_up_step()``.

    Args:
        policy: the policy to warm up.
        fused_kernels: the fused Longhorn kernels' warm-up (:func:`robossm_ros.models.longhorn_fused.warm_up`,
            False where numba is unavailable) for a RoboSSM policy; None for a policy without them. A failure
            of it is reported in the text returned, never raised: a warm-up never stops a node.

    Returns:
        What was done and how long it took, for a log line.
    """
    t0 = time.perf_counter()
    done = []
    if fused_kernels is not None:
        try:
            done.append("fused Longhorn kernels" if fused_kernels() else "no fused kernels (numba unavailable)")
        except Exception as exc:  # noqa: BLE001 - the scan falls back to blockwise without the fused kernels
            done.append(f"fused Longhorn kernels failed to warm up ({type(exc).__name__}: {exc})")
    if policy.config.use_prompts:
        T = WARM_UP_PREFILL_STEPS
        policy.prefill([blank_episode(T, policy.config.encoder.image_size)], language=blank_language(policy.config))
        done.append(f"a {T}-step prefill")
    policy.warm_up_step()
    done.append(f"{WARM_UP_CONTROL_STEPS} control steps")
    return f"warmed up in {time.perf_counter() - t0:.2f} s: " + ", ".join(done)
