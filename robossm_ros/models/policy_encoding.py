"""Observation encoding: raw observations -> the backbone's per-step input (B, T, d_model).

Proprio goes through the policy's normalisation (its :class:`~robossm_ros.models.normalization.Normalizer`)
before the encoder sees it; camera frames go in as uint8 (the CNN scales them), or as their precomputed CNN
features (frozen-encoder training). These functions take the encoder and the normaliser rather than the
policy: the policy's compiled control step compiles :func:`embed_frames` as an unbound function, so that a
copy of the policy encodes with its own weights.
"""
from __future__ import annotations

from collections.abc import Mapping

import torch

from robossm_ros.data.episode import CAMERAS
from robossm_ros.models.encoders import FEATURE_SUFFIX, ObservationEncoder
from robossm_ros.models.normalization import Normalizer

PREFILL_ENCODE_CHUNK = 64
"""Frames encoded at once during prefill: bounds the CNN's activation memory (~4 MB per chunk at 64 px). Small
chunks are also faster: a chunk's activations stay in the cache and reuse the allocator's pages (a 32-demo
prefill 0.1 s faster than at 512 on 2026-12-24's machine, README "Runtime")."""


def has_camera_features(batch: Mapping) -> bool:
    """Whether a training batch holds precomputed camera features ("agentview_feat", ...) instead of frames."""
    return any(f"{cam}{FEATURE_SUFFIX}" in batch for cam in CAMERAS)


def _language(encoder: ObservationEncoder, language, device) -> torch.Tensor | None:
    """The language embedding as a tensor on ``device`` for an encoder with language; None for one without."""
    return None if not encoder.use_language else torch.as_tensor(language, device=device)


def embed_frames(encoder: ObservationEncoder, normalizer: Normalizer, agentview: torch.Tensor,
                 wrist: torch.Tensor, proprio: torch.Tensor, language, chunk: int | None = None) -> torch.Tensor:
    """The per-step embedding of raw observations, unchecked (callers check with :mod:`policy_inputs`).

    Args:
        encoder, normalizer: the policy's.
        agentview, wrist: (B, T, S, S, 3) uint8 frames.
        proprio: (B, T, 9) raw joint positions and gripper.
        language: (B, language_dim) embedding for an encoder with language; ignored by one without.
        chunk: encode this many frames at a time (bounds the CNN's memory); None = all at once.

    Returns:
        (B, T, d_model).
    """
    T = proprio.shape[1]
    p = normalizer.proprio(proprio)
    lang = _language(encoder, language, p.device)
    if chunk is None or T <= chunk:
        return encoder({"agentview": agentview, "wrist": wrist}, p, lang)
    return torch.cat([encoder({"agentview": agentview[:, i:i + chunk], "wrist": wrist[:, i:i + chunk]},
                              p[:, i:i + chunk], lang) for i in range(0, T, chunk)], dim=1)


def embed_features(encoder: ObservationEncoder, normalizer: Normalizer,
                   camera_features: Mapping[str, torch.Tensor], proprio: torch.Tensor, language) -> torch.Tensor:
    """:func:`embed_frames` with the camera CNNs skipped: equal to it on the frames the features come from.

    Args:
        encoder, normalizer: the policy's.
        camera_features: camera name -> (B, T, camera_feat), the output of ``encoder.cameras[cam]`` on that
            camera's frames.
        proprio, language: as for :func:`embed_frames`.

    Returns:
        (B, T, d_model).
    """
    p = normalizer.proprio(proprio)
    return encoder.fuse_features(camera_features, p, _language(encoder, language, p.device))


def embed_batch(encoder: ObservationEncoder, normalizer: Normalizer, batch: Mapping) -> torch.Tensor:
    """The per-step embedding (B, T, d_model) of a training batch: from its camera features where it holds
    them (:func:`has_camera_features`), else from its frames. ``batch`` as ``SequencePolicy.forward`` takes it."""
    if has_camera_features(batch):
        return embed_features(encoder, normalizer, {cam: batch[f"{cam}{FEATURE_SUFFIX}"] for cam in CAMERAS},
                              batch["proprio"], batch.get("language"))
    return embed_frames(encoder, normalizer, batch["agentview"], batch["wrist"], batch["proprio"],
                        batch.get("language"))
