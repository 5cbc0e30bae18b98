"""Finiteness in the dtype the model computes in: no value that overflows may reach a recurrent state.

A joint value can be finite in float64 (the wire, the bag) and still poison the policy: 1e300 becomes
inf when cast to float32, 1e38 becomes inf after normalisation ((x - mean) / std with std ~ 0.01), and a
Longhorn (or KV-cache) state that once held an inf or NaN answers NaN for the rest of the episode
(for a prompt bag: for ever). So:

- :func:`proprio_problem` normalises the proprio exactly as the policy does (its normaliser, in its
  dtype) and says which value does not survive;
- :func:`state_problem` checks a policy state after a step or a prefill (for the KV cache only the
  slots written since a given step, so a step stays O(1));
- :func:`checked_step` is ``policy.step`` with both checks around it: it raises
  :class:`NonFiniteError` *before* the caller replaces its state, so the caller keeps the previous
  state and the next valid observation is answered as if the bad one never came.

ROS-free; used by policy_node and its prompt manager.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from robossm_ros.data.episode import GRIPPER_DIM, JOINT_DIM

_NAMES = [f"joint_pos[{i}]" for i in range(JOINT_DIM)] + [f"gripper[{i}]" for i in range(GRIPPER_DIM)]


class NonFiniteError(ValueError):
    """An input or a result that is not finite in the model's dtype; the message says which value."""


def model_dtype(policy) -> torch.dtype:
    return policy.head[0].weight.dtype


def proprio_problem(policy, proprio) -> str | None:
    """Why the (T, 9) or (9,) proprio (joint_pos then gripper) cannot be fed to ``policy`` (None if it can).

    The check runs after the policy's own normalisation, in its dtype: a value that is finite in float64
    but overflows there is reported with its position, raw value and the dtype.
    """
    raw = np.asarray(proprio, dtype=np.float64)
    rows = raw.reshape(-1, raw.shape[-1]) if raw.size else raw.reshape(0, len(_NAMES))
    with torch.no_grad():
        normed = policy.normalizer.proprio(torch.from_numpy(rows))
        ok = torch.isfinite(normed).all(dim=-1)
    if bool(ok.all()):
        return None
    t = int((~ok).nonzero()[0, 0])
    col = int((~torch.isfinite(normed[t])).nonzero()[0, 0])
    name = _NAMES[col] if col < len(_NAMES) else f"proprio[{col}]"
    where = f"step {t}: " if raw.ndim > 1 else ""
    value = rows[t, col]
    if not np.isfinite(value):
        return f"{where}{name} is {value!r}"
    return (f"{where}{name} = {value:.6g} is not finite in {str(normed.dtype).removeprefix('torch.')} after "
            f"normalisation (the model computes in {str(model_dtype(policy)).removeprefix('torch.')})")


def _bad(t: torch.Tensor | None) -> bool:
    return t is not None and t.numel() > 0 and t.is_floating_point() and not bool(torch.isfinite(t).all())


def state_problem(state, since: int = 0) -> str | None:
    """Why a :class:`~robossm_ros.models.policy.PolicyState` is not finite (None if it is).

    Args:
        state: a policy state (Longhorn: every layer's conv and SSM state, a few hundred KB at most;
            ICRT's KV cache: only the slots written from step ``since`` on).
        since: for the KV cache, the first slot to check (the state's length before the step).
    """
    bb = getattr(state, "backbone", state)
    if _bad(getattr(state, "language", None)):
        return "the language embedding is not finite"
    if hasattr(bb, "ssm"):  # LonghornState
        tensors = [t.reshape(-1) for t in (*bb.conv, *bb.ssm)
                   if t is not None and t.numel() > 0 and t.is_floating_point()]
        if not tensors or bool(torch.isfinite(torch.cat(tensors)).all()):
            return None  # every layer in one check (0.09 -> 0.05 ms a control step here); else find the layer
        for i, (c, s) in enumerate(zip(bb.conv, bb.ssm)):
            if _bad(c) or _bad(s):
                return f"the Longhorn state of layer {i} is not finite"
        return None
    if hasattr(bb, "k") and hasattr(bb, "length"):  # KVCache
        lo, hi = max(0, int(since)), int(bb.length)
        if _bad(bb.k[..., lo:hi, :]) or _bad(bb.v[..., lo:hi, :]):
            return f"the KV cache is not finite in steps {lo}..{hi - 1}"
        return None
    return None


def checked_step(policy, obs: Mapping, state, gamma: float = 1.0):
    """``policy.step(obs, state, gamma)``, refusing what would put a non-finite value in the state.

    Returns:
        (action, new_state) as ``policy.step``.

    Raises:
        NonFiniteError: the proprio does not survive normalisation in the model's dtype, or the step's
            state or action is not finite. ``state`` is untouched either way (``policy.step`` never
            modifies the state it is given), so the caller just keeps it.
        ValueError: a malformed observation (from ``policy.step``).
    """
    problem = proprio_problem(policy, obs["proprio"]) if "proprio" in obs else None
    if problem:
        raise NonFiniteError(f"proprio: {problem}")
    action, new_state = policy.step(obs, state, gamma=gamma)
    problem = state_problem(new_state, since=getattr(state, "steps", 0))
    if problem is None and not np.all(np.isfinite(action)):
        problem = "the action is not finite"
    if problem:
        raise NonFiniteError(f"{problem} after this observation (its values overflow inside the model)")
    return action, new_state
