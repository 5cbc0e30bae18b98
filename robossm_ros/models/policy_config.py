"""The fields every policy's config has, and the variants of its conditioning.

Each architecture's config (``RoboSSMConfig``, ``ICRTConfig``) subclasses :class:`PolicyConfig`, adds its
backbone's fields and names its presets in ``PRESETS``; :meth:`PolicyConfig.from_name` combines a preset with
a variant of :data:`VARIANTS`.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields

from robossm_ros.models.encoders import EncoderConfig
from robossm_ros.models.policy_loss import LOSSES

VARIANTS = {
    "icil": dict(use_prompts=True, use_language=False),  # the paper's RoboSSM / ICRT
    "icil-lang": dict(use_prompts=True, use_language=True),  # "w/ lang"
    "mtl": dict(use_prompts=False, use_language=True),  # MTL-SSM / MTL-TF: no prompts, language only
}
"""The conditioning of a policy: variant name -> the PolicyConfig fields it sets."""


@dataclass
class PolicyConfig:
    """Fields every policy has; RoboSSMConfig and ICRTConfig add their backbone's."""

    d_model: int = 256
    """Backbone width."""
    n_layer: int = 4
    """Backbone blocks (paper: 4)."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """Observation encoder sizes (image size lives here)."""
    use_prompts: bool = True
    """In-context imitation: the sequence starts with prompt demonstrations. False for the MTL baselines."""
    use_language: bool = False
    """Condition every step on a language embedding (the 'w/ lang' and MTL variants)."""
    loss: str = "l1"
    """'l1' or 'mse' on normalised actions. L1 by default: demonstrations of a task are multimodal (pauses,
    approach offsets) and L1 regresses to the median, not an in-between mean; the gripper is a binary +-1,
    which L1 keeps crisp; and it is robust to the occasional outlier action."""

    def __post_init__(self):
        if isinstance(self.encoder, dict):
            self.encoder = EncoderConfig(**self.encoder)
        for name in ("d_model", "n_layer"):
            if getattr(self, name) < 1:
                raise ValueError(f"{type(self).__name__}.{name} must be >= 1, got {getattr(self, name)}")
        if self.loss not in LOSSES:
            raise ValueError(f"{type(self).__name__}.loss must be one of {LOSSES}, got {self.loss!r}")
        if not self.use_prompts and not self.use_language:
            raise ValueError(f"{type(self).__name__}: a policy without prompts needs use_language=True "
                             "(the MTL baselines are conditioned on the task's language embedding)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping, source: str = "config") -> "PolicyConfig":
        """Build from :meth:`to_dict` output.

        Args:
            d: the fields, the encoder's as a mapping (a checkpoint's config.json holds them so).
            source: what an error names (e.g. the config file).

        Raises:
            ValueError: naming ``source`` and any unknown or missing key.
        """
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"{source}: unknown {cls.__name__} field(s) {unknown}")
        missing = sorted(names - set(d))
        if missing:
            raise ValueError(f"{source}: missing {cls.__name__} field(s) {missing}")
        enc = d["encoder"]
        enc_names = {f.name for f in fields(EncoderConfig)}
        if isinstance(enc, Mapping):
            enc = {**EncoderConfig.OPTIONAL, **enc}  # an encoder field the checkpoint lacks takes its OPTIONAL value
        if not isinstance(enc, Mapping) or set(enc) != enc_names:
            got = sorted(enc) if isinstance(enc, Mapping) else type(enc).__name__
            raise ValueError(f"{source}: field 'encoder' must have keys {sorted(enc_names)}, got {got}")
        return cls(**{**d, "encoder": EncoderConfig(**enc)})

    @classmethod
    def from_name(cls, name: str, variant: str = "icil", **overrides) -> "PolicyConfig":
        """A named preset (see the subclass's PRESETS) for a variant in VARIANTS, with field overrides.

        Raises:
            ValueError: an unknown preset or variant, naming the known ones.
        """
        presets = getattr(cls, "PRESETS", {})
        if name not in presets:
            raise ValueError(f"unknown {cls.__name__} preset {name!r}; choose from {sorted(presets)}")
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {sorted(VARIANTS)}")
        kw = {**presets[name], **VARIANTS[variant], **overrides}
        if isinstance(kw.get("encoder"), Mapping):
            kw["encoder"] = EncoderConfig(**kw["encoder"])
        return cls(**kw)

