"""Checks of what callers give a policy, and the tensors that becomes.

Every check raises ValueError naming the field, demonstration or observation at fault and what was expected.
The conversions put the checked arrays on the policy's device with a leading batch axis of 1.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from robossm_ros.data.episode import ACTION_DIM, CAMERAS, PROPRIO_DIM, Episode
from robossm_ros.models.encoders import FEATURE_SUFFIX, EncoderConfig
from robossm_ros.models.policy_config import PolicyConfig
from robossm_ros.models.policy_encoding import has_camera_features

# ----------------------------------------------------------------------------- settings of a call


def check_gamma(gamma: float) -> float:
    """gamma, Longhorn's test-time beta-scaling, as a float. Raises ValueError outside (0, 1]."""
    if not 0.0 < float(gamma) <= 1.0:
        raise ValueError(f"gamma (beta-scaling) must be in (0, 1], got {gamma}")
    return float(gamma)


def check_repeats(value, name: str) -> int:
    """How many times time dilation repeats each frame, as an int. Raises ValueError naming ``name`` unless it
    is a positive integer."""
    if int(value) != value or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value}")
    return int(value)


def check_language(language, batch: int, dim: int, field_name: str, policy_name: str) -> None:
    """The language embedding of a policy with language: a finite float (batch, dim) array.

    Raises:
        ValueError: naming ``field_name`` (and the policy, when the embedding is missing).
    """
    if language is None:
        raise ValueError(f"{field_name}: this {policy_name} policy uses language; give a ({batch}, {dim}) "
                         "sentence embedding")
    language = torch.as_tensor(language)
    if tuple(language.shape) != (batch, dim) or not language.is_floating_point():
        raise ValueError(f"{field_name} must be a float ({batch}, {dim}) embedding, got "
                         f"{language.dtype} {tuple(language.shape)}")
    if not bool(torch.isfinite(language).all()):
        raise ValueError(f"{field_name} contains NaN or inf")


# ----------------------------------------------------------------------------- training batches


def batch_spec(batch: Mapping, encoder: EncoderConfig,
               need_actions: bool) -> dict[str, tuple[torch.dtype | None, tuple[int, ...]]]:
    """The fields a batch must hold, in the order they are checked: key -> (dtype, or None for any finite
    float; the shape after (B, T)). Camera frames, or their features where the batch holds any."""
    if has_camera_features(batch):
        spec = {f"{cam}{FEATURE_SUFFIX}": (None, (encoder.camera_feat,)) for cam in CAMERAS}
    else:
        S = encoder.image_size
        spec = {cam: (torch.uint8, (S, S, 3)) for cam in CAMERAS}
    spec["proprio"] = (None, (PROPRIO_DIM,))
    if need_actions:
        spec.update(actions=(None, (ACTION_DIM,)), mask=(torch.bool, ()))
    return spec


def _batch_tensor(batch: Mapping, key: str) -> torch.Tensor:
    if key not in batch:
        raise ValueError(f"batch: missing field {key!r}")
    v = batch[key]
    if not isinstance(v, torch.Tensor):
        raise ValueError(f"batch[{key!r}] must be a torch.Tensor, got {type(v).__name__}")
    return v


def check_field(key: str, v: torch.Tensor, dtype: torch.dtype | None, shape: tuple) -> None:
    """``batch[key]`` has ``shape`` (B, T, *tail) and ``dtype``; None = any floating dtype, every value finite."""
    if tuple(v.shape) != shape:
        tail = shape[2:]
        raise ValueError(f"batch[{key!r}] must have shape (B, T{''.join(f', {d}' for d in tail)}) = "
                         f"{shape}, got {tuple(v.shape)}")
    if dtype is not None and v.dtype != dtype:
        raise ValueError(f"batch[{key!r}] must be {dtype}, got {v.dtype}")
    if dtype is None:
        if not v.is_floating_point():
            raise ValueError(f"batch[{key!r}] must be floating point, got {v.dtype}")
        if not bool(torch.isfinite(v).all()):
            raise ValueError(f"batch[{key!r}] contains NaN or inf")


def check_mask(mask: torch.Tensor) -> None:
    """A (B, T) loss mask: every sequence has a valid (True) step, and padding (False) only at its end."""
    if not bool(mask.any(1).all()):
        raise ValueError("batch['mask']: every sequence needs at least one valid (True) step")
    if bool((mask[:, 1:] & ~mask[:, :-1]).any()):
        raise ValueError("batch['mask']: padding (False) must be at the end of each sequence "
                         "(a causal model lets earlier padding leak into later steps)")


def check_batch(batch: Mapping, config: PolicyConfig, policy_name: str, need_actions: bool) -> tuple[int, int]:
    """A batch as ``SequencePolicy.forward`` takes it (``need_actions``) or ``encode`` does.

    Returns:
        (B, T), the batch and sequence sizes every field shares.

    Raises:
        ValueError: naming the field that is missing, mis-shaped, of the wrong dtype or not finite, or a bad
            mask.
    """
    if not isinstance(batch, Mapping):
        raise ValueError(f"batch must be a dict of tensors, got {type(batch).__name__}")
    B = T = None
    for key, (dtype, tail) in batch_spec(batch, config.encoder, need_actions).items():
        v = _batch_tensor(batch, key)
        if B is None and v.dim() >= 2:  # the first field with a (B, T) sets it for all
            B, T = v.shape[:2]
        check_field(key, v, dtype, (B, T, *tail))
    if T == 0:
        raise ValueError("batch: sequences have no time steps (T = 0)")
    if need_actions:
        check_mask(batch["mask"])
    if config.use_language:
        check_language(batch.get("language"), B, config.encoder.language_dim, "batch['language']", policy_name)
    return B, T


# ----------------------------------------------------------------------------- episodes and observations


def episode_tensors(episode: Episode, image_size: int, device,
                    source: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A recorded episode's observations, checked, as the encoder takes them.

    Args:
        episode: a prompt demonstration or a recorded rollout.
        image_size: the encoder's (``EncoderConfig.image_size``).
        device: where the tensors go.
        source: what an error names (e.g. "prompt[2]").

    Returns:
        (agentview, wrist, proprio): (1, T, S, S, 3) uint8 twice, (1, T, 9).

    Raises:
        ValueError: naming ``source``: a malformed episode, images of another size, a non-finite proprio.
    """
    episode.validate(source)
    S = image_size
    if episode.image_size != (S, S):
        raise ValueError(f"{source}: images are {episode.image_size[0]}x{episode.image_size[1]}, this policy "
                         f"expects {S}x{S} (encoder.image_size)")
    proprio = episode.proprio
    if not np.all(np.isfinite(proprio)):
        raise ValueError(f"{source}: joint_pos/gripper contain NaN or inf")
    return (torch.from_numpy(np.ascontiguousarray(episode.agentview)).to(device)[None],
            torch.from_numpy(np.ascontiguousarray(episode.wrist)).to(device)[None],
            torch.from_numpy(proprio).to(device)[None])


def observation_tensors(obs: Mapping, image_size: int,
                        device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One control step's observation, checked, as the encoder takes it.

    Args:
        obs: {"agentview": (S, S, 3) uint8, "wrist": (S, S, 3) uint8, "proprio": (9,) float}.
        image_size: S, the encoder's.
        device: where the tensors go.

    Returns:
        (agentview, wrist, proprio): (1, 1, S, S, 3) uint8 twice, (1, 1, 9) float64.

    Raises:
        ValueError: naming the field that is missing, mis-shaped or not finite.
    """
    if not isinstance(obs, Mapping):
        raise ValueError(f"obs must be a dict with {CAMERAS} and 'proprio', got {type(obs).__name__}")
    S = image_size
    out = []
    for cam in CAMERAS:
        if cam not in obs:
            raise ValueError(f"obs: missing field {cam!r}")
        img = np.asarray(obs[cam])
        if img.dtype != np.uint8 or img.shape != (S, S, 3):
            raise ValueError(f"obs[{cam!r}] must be uint8 ({S}, {S}, 3), got {img.dtype} {img.shape}")
        out.append(torch.from_numpy(np.ascontiguousarray(img)).to(device).view(1, 1, S, S, 3))
    if "proprio" not in obs:
        raise ValueError("obs: missing field 'proprio'")
    p = np.asarray(obs["proprio"], dtype=np.float64)
    if p.shape != (PROPRIO_DIM,):
        raise ValueError(f"obs['proprio'] must have shape ({PROPRIO_DIM},) (7 joints + 2 gripper), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"obs['proprio'] contains NaN or inf: {p.tolist()}")
    out.append(torch.from_numpy(p).to(device).view(1, 1, PROPRIO_DIM))
    return tuple(out)
