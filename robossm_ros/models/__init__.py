"""Policies: RoboSSM (Longhorn backbone), the ICRT Transformer baseline, their MTL variants, checkpoints.

    from robossm_ros.models import RoboSSMConfig, RoboSSMPolicy, load_policy
    policy = RoboSSMPolicy(RoboSSMConfig.from_name("cpu"))          # or ("paper"), variant="mtl"
    state = policy.prefill(prompt_episodes)
    action, state = policy.step(obs, state)
"""
from robossm_ros.models.checkpoint import (CheckpointError, checkpoint_digest, checkpoint_image_size, load_policy,
                                           read_checkpoint_info, save_policy)
from robossm_ros.models.icrt import ICRTConfig, ICRTPolicy
from robossm_ros.models.normalization import compute_normalization
from robossm_ros.models.policy import PolicyState, SequencePolicy, dilate
from robossm_ros.models.policy_config import VARIANTS, PolicyConfig
from robossm_ros.models.registry import MODEL_NAMES, MTL_MODEL_TYPES, POLICY_CLASSES, build_policy
from robossm_ros.models.robossm import RoboSSMConfig, RoboSSMPolicy

__all__ = ["CheckpointError", "checkpoint_digest", "checkpoint_image_size", "load_policy", "read_checkpoint_info",
           "save_policy", "ICRTConfig", "ICRTPolicy", "VARIANTS", "PolicyConfig", "PolicyState", "SequencePolicy",
           "compute_normalization", "dilate", "MODEL_NAMES", "MTL_MODEL_TYPES", "POLICY_CLASSES", "build_policy",
           "RoboSSMConfig", "RoboSSMPolicy"]
