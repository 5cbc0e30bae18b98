"""The model types: one table from a name to its policy and config classes, and the one builder.

A policy is two choices. Its architecture, the ``model_type`` a checkpoint records: "robossm" (Longhorn
backbone) or "icrt" (Transformer). And its conditioning, a variant in
:data:`~robossm_ros.models.policy_config.VARIANTS`: "icil" (prompt demonstrations), "icil-lang" (prompts and the
task's language embedding) or "mtl" (language only, no prompts). The multi-task baselines of the paper have
names of their own, each policy class's ``mtl_name``: "mtl-ssm" is a robossm policy with the "mtl" variant,
"mtl-tf" an icrt one.
"""
from __future__ import annotations

from robossm_ros.models.icrt import ICRTPolicy
from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.policy_config import PolicyConfig
from robossm_ros.models.robossm import RoboSSMPolicy

POLICY_CLASSES: dict[str, type[SequencePolicy]] = {cls.model_type: cls for cls in (RoboSSMPolicy, ICRTPolicy)}
"""Architecture (a checkpoint's ``model_type``) -> policy class; its config class is the class's
``config_class``."""
MTL_MODEL_TYPES: dict[str, str] = {cls.mtl_name: cls.model_type for cls in POLICY_CLASSES.values()}
"""Name of a multi-task baseline -> its architecture ("mtl-ssm" -> "robossm"); its variant is "mtl"."""
MODEL_NAMES: tuple[str, ...] = (*POLICY_CLASSES, *MTL_MODEL_TYPES)
"""Every name of a model: an architecture (conditioned on prompts, optionally with language) or an MTL
baseline."""


def policy_class(model_type: str) -> type[SequencePolicy]:
    """The policy class of an architecture. Raises ValueError naming the known ones."""
    if model_type not in POLICY_CLASSES:
        raise ValueError(f"unknown model type {model_type!r}; choose from {sorted(POLICY_CLASSES)}")
    return POLICY_CLASSES[model_type]


def build_policy(model_type: str, config: PolicyConfig) -> SequencePolicy:
    """A freshly initialised policy of ``model_type`` ('robossm' or 'icrt') from its config dataclass.

    Raises:
        ValueError: an unknown model type. TypeError: a config of another architecture.
    """
    return policy_class(model_type)(config)
