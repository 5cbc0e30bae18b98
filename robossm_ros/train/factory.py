"""The policy a TrainConfig names, freshly initialised."""
from __future__ import annotations

from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.registry import build_policy, policy_class
from robossm_ros.train.config import TrainConfig


def untrained_policy(cfg: TrainConfig) -> SequencePolicy:
    """A freshly initialised policy for ``cfg`` (architecture, size preset, variant, image size, keypoints)."""
    config_cls = policy_class(cfg.model_type).config_class
    base = config_cls.from_name(cfg.size, cfg.variant)
    # the run's image size (TrainConfig.image_size, by default data.episode.IMAGE_SIZE) is the one the bags, the
    # training cache and the encoder share: it replaces whatever the size preset's encoder names
    base.encoder.image_size = cfg.image_size
    base.encoder.keypoints = cfg.keypoints
    return build_policy(cfg.model_type, config_cls.from_dict(base.to_dict(), source=f"size preset {cfg.size!r}"))
