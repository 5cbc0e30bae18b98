"""Observation encoder shared by every policy: one small CNN per RGB camera, an MLP for proprio, an
optional language embedding, concatenated and projected by an MLP to the backbone width (d_model).

Actions are never inputs (the paper's setting: the backbone sees observations only, so RoboSSM vs ICRT
compares backbones, not input formats).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from robossm_ros.data.episode import CAMERAS, IMAGE_SIZE, PROPRIO_DIM, check_image_size
from robossm_ros.models.linear import Linear

LANGUAGE_DIM = 384  # all-MiniLM-L6-v2 sentence embeddings
CHANNELS_LAST_MIN_BATCH = 64  # frames from which a no-grad CNN call runs channels-last (see CameraCNN.forward)
MAX_KEYPOINTS = 256
FEATURE_SUFFIX = "_feat"  # batch key of a camera's precomputed CNN features: "agentview_feat", "wrist_feat"
TINY_ENCODER = dict(image_size=32, cnn_width=4, camera_feat=16, proprio_feat=8, language_feat=8)
"""The encoder sizes of every architecture's "tiny" preset (tests only): 32 px images, a few channels."""


@dataclass
class EncoderConfig:
    """Sizes of the observation encoder."""

    image_size: int = IMAGE_SIZE
    """Square camera images, pixels per side, in ``robossm_ros.data.episode.IMAGE_SIZE_RANGE``. The default
    is the project's: rendering costs about the same at 64, 84 or 128 px, a training step grows with it."""
    cnn_width: int = 16
    """Channels of the first conv layer; layers use w, 2w, 4w, 8w. 16 keeps the encoder, which dominates a
    CPU training step, small."""
    camera_feat: int = 128
    """Feature size per camera after the CNN."""
    proprio_feat: int = 64
    """Feature size of the proprio MLP (input: 7 joint positions + 2 gripper fingers, normalised)."""
    language_feat: int = 64
    """Feature size the language embedding is projected to (used only when the policy has language)."""
    language_dim: int = LANGUAGE_DIM
    """Size of the language embedding vector given as input (384 for all-MiniLM-L6-v2)."""
    keypoints: int = 0
    """Spatial-softmax keypoints per camera added to the 4x4 grid features (0 = the paper's encoder, grid
    only). Each is the expected (x, y) image position of a learned map on the stride-8 feature grid
    (Levine et al. 2016; robomimic's encoders end in one): a position finer than a grid cell, which a
    grasp needs."""

    OPTIONAL = {"keypoints": 0}
    """Fields a checkpoint's config may lack, each with the value a missing one means."""

    def __post_init__(self):
        check_image_size(self.image_size, "EncoderConfig.image_size")
        for name in ("cnn_width", "camera_feat", "proprio_feat", "language_feat", "language_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"EncoderConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.keypoints <= MAX_KEYPOINTS:
            raise ValueError(f"EncoderConfig.keypoints must be in [0, {MAX_KEYPOINTS}], got {self.keypoints}")


class SpatialSoftmax(nn.Module):
    """Expected image coordinates of ``keypoints`` learned maps: (N, C, H, W) -> (N, 2 * keypoints) in [-1, 1]
    (x then y for each map)."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.maps = nn.Conv2d(channels, keypoints, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        N, _, H, W = x.shape
        attn = self.maps(x).flatten(2).softmax(-1)  # (N, K, H*W)
        ys = torch.linspace(-1.0, 1.0, H, dtype=attn.dtype, device=attn.device)
        xs = torch.linspace(-1.0, 1.0, W, dtype=attn.dtype, device=attn.device)
        grid_x = xs.repeat(H)  # (H*W,), row-major like flatten
        grid_y = ys.repeat_interleave(W)
        return torch.cat([(attn * grid_x).sum(-1), (attn * grid_y).sum(-1)], dim=-1)


class CameraCNN(nn.Module):
    """Four 3x3 stride-2 convs (w, 2w, 4w, 8w) with SiLU, pooled to 4x4 (a no-op at 64 px), a linear layer;
    with ``keypoints`` > 0, a spatial softmax on the stride-8 map (after the third conv) adds each keypoint's
    (x, y) to the grid features before the linear layer.

    Flattening a 4x4 grid rather than global pooling keeps where things are, which a manipulation policy needs.
    """

    def __init__(self, width: int, out_features: int, keypoints: int = 0):
        super().__init__()
        chans = [3, width, 2 * width, 4 * width, 8 * width]
        layers: list[nn.Module] = []
        for c_in, c_out in zip(chans[:-1], chans[1:]):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.SiLU()]
        self.convs = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.keypoints = SpatialSoftmax(4 * width, keypoints) if keypoints else None
        self.proj = Linear(8 * width * 16 + 2 * keypoints, out_features)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Args: images (N, H, W, 3) uint8. Returns: (N, out_features)."""
        dtype = self.proj.weight.dtype
        # Memory layout only (the result is the same to rounding): NCHW-contiguous for small batches - for a
        # channels-last input the conv re-lays out its weights on every call (a copy of each layer's weights,
        # which costs more than a batch-1 image's convolution) - but channels-last for large batches without
        # gradients (prefill, feature caching), where oneDNN's NHWC kernels are faster.
        layout = (torch.channels_last if images.shape[0] >= CHANNELS_LAST_MIN_BATCH and not torch.is_grad_enabled()
                  else torch.contiguous_format)
        x = images.permute(0, 3, 1, 2).to(dtype, copy=True, memory_format=layout)  # (N, 3, H, W)
        x = x.mul_(2.0 / 255.0).sub_(1.0)  # in [-1, 1]; in place: x is this call's own copy
        *convs, pool, flatten = self.convs
        points = None
        for k, layer in enumerate(convs):
            x = layer(x)
            if k == 5 and self.keypoints is not None:  # after the third conv's SiLU: the stride-8 map
                points = self.keypoints(x)
        if x.shape[-2:] != (4, 4):  # at 64 px the grid is already 4x4: skip the pool (a per-step kernel call)
            x = pool(x)
        x = flatten(x)
        return self.proj(x if points is None else torch.cat([x, points.to(x.dtype)], dim=-1))


class ObservationEncoder(nn.Module):
    """Per-step embedding (B, T, d_model) of two camera images, proprio and (optionally) language."""

    def __init__(self, cfg: EncoderConfig, d_model: int, use_language: bool = False):
        super().__init__()
        self.cfg, self.use_language = cfg, use_language
        self.cameras = nn.ModuleDict({cam: CameraCNN(cfg.cnn_width, cfg.camera_feat, cfg.keypoints)
                                      for cam in CAMERAS})
        self.proprio = nn.Sequential(Linear(PROPRIO_DIM, cfg.proprio_feat), nn.SiLU(),
                                     Linear(cfg.proprio_feat, cfg.proprio_feat))
        fused = len(CAMERAS) * cfg.camera_feat + cfg.proprio_feat
        if use_language:
            self.language = Linear(cfg.language_dim, cfg.language_feat)
            fused += cfg.language_feat
        self.fuse = nn.Sequential(Linear(fused, d_model), nn.SiLU(), Linear(d_model, d_model))

    def forward(self, images: dict[str, torch.Tensor], proprio: torch.Tensor,
                language: torch.Tensor | None = None) -> torch.Tensor:
        """Args:
            images: camera name -> (B, T, H, W, 3) uint8.
            proprio: (B, T, 9) normalised joint positions and gripper.
            language: (B, language_dim) sentence embedding, required iff the encoder uses language.

        Returns:
            (B, T, d_model).
        """
        B, T = proprio.shape[:2]
        cams = {cam: self.cameras[cam](images[cam].reshape(B * T, *images[cam].shape[2:])).view(B, T, -1)
                for cam in CAMERAS}
        return self.fuse_features(cams, proprio, language)

    def fuse_features(self, camera_features: dict[str, torch.Tensor], proprio: torch.Tensor,
                      language: torch.Tensor | None = None) -> torch.Tensor:
        """The encoder after its camera CNNs: camera features (B, T, camera_feat) per camera (the CNNs'
        outputs, e.g. precomputed once for frozen-encoder training), proprio (B, T, 9), language -> (B, T, d_model)."""
        B, T = proprio.shape[:2]
        dtype = self.fuse[0].weight.dtype
        feats = [camera_features[cam].to(dtype) for cam in CAMERAS]
        feats.append(self.proprio(proprio))
        if self.use_language:
            lang = self.language(language.to(self.fuse[0].weight.dtype))  # (B, language_feat)
            feats.append(lang.unsqueeze(1).expand(B, T, -1))
        return self.fuse(torch.cat(feats, dim=-1))
