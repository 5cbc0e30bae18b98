"""RoboSSM: observation encoder -> stack of Longhorn blocks -> 7-D action head.

Prompted with demonstrations of a task (prefill), it then acts step by step with O(1) cost per step,
whatever the prompt length. With ``use_prompts=False, use_language=True`` it is the MTL-SSM baseline.
"""
from __future__ import annotations

from dataclasses import dataclass

from robossm_ros.models.encoders import TINY_ENCODER
from robossm_ros.models.longhorn import LonghornStack
from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.policy_config import PolicyConfig


@dataclass
class RoboSSMConfig(PolicyConfig):
    """RoboSSM hyperparameters (policy fields in PolicyConfig, Longhorn fields here)."""

    d_state: int = 16
    """Longhorn key/query size m (paper: 16); the state per channel is d_state numbers."""
    expand: int = 2
    """d_inner = expand * d_model, as in Mamba/Longhorn."""
    d_conv: int = 4
    """Width of the causal depthwise conv before the scan."""
    dt_rank: int = 0
    """Rank of the beta (dt) head; 0 = ceil(d_model / 16) as in Mamba."""

    PRESETS = {
        # The paper's configuration: 4 Longhorn blocks, d = 512, m = 16 (~6.7M backbone parameters).
        "paper": dict(d_model=512, n_layer=4, d_state=16),
        # CPU default for training: d_model 256 costs little more per training step than 128 at
        # batch 4 x 750 steps, because the image encoder dominates.
        "cpu": dict(d_model=256, n_layer=4, d_state=16),
        # Tests only.
        "tiny": dict(d_model=32, n_layer=2, d_state=4, encoder=TINY_ENCODER),
    }

    def __post_init__(self):
        super().__post_init__()
        for name, low in (("d_state", 1), ("expand", 1), ("d_conv", 2), ("dt_rank", 0)):
            if getattr(self, name) < low:
                raise ValueError(f"RoboSSMConfig.{name} must be >= {low}, got {getattr(self, name)}")


class RoboSSMPolicy(SequencePolicy):
    """The RoboSSM policy (or MTL-SSM); see :class:`~robossm_ros.models.policy.SequencePolicy` for the API."""

    model_type = "robossm"
    mtl_name = "mtl-ssm"
    config_class = RoboSSMConfig

    def build_backbone(self, config: RoboSSMConfig) -> LonghornStack:
        return LonghornStack(config.d_model, config.n_layer, config.d_state, config.expand, config.d_conv,
                             config.dt_rank)
