"""The policy API every model shares (RoboSSM, ICRT, and their MTL variants).

A policy is observation encoder -> causal sequence backbone -> action head. The backbone (Longhorn stack
or Transformer) offers ``forward(h, state, gamma, return_state) -> (features, state)`` and
``initial_state(batch)``; everything else lives here:

- ``forward(batch) -> (loss, metrics)`` for training on prompt demos + query demo concatenated in time;
- ``prefill(prompt) -> state`` folds demonstrations into a recurrent state (or extends a state with more);
- ``step(obs, state) -> (action, state)`` one control step, raw observation in, raw 7-D action out;
- ``encode(batch)`` per-step latent features (for latent t-SNE plots).

State semantics: ``step`` and ``prefill`` never modify the state they are given; they return a new one.
So one prefilled prompt state can start any number of episodes (``state.clone()`` makes an explicit
independent copy; for the Transformer the KV cache is shared copy-on-write, so keeping old states is safe).
"""
from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import nn

from robossm_ros.data.episode import ACTION_DIM, CAMERAS, PROPRIO_DIM, Episode, EpisodeInfo
from robossm_ros.models.compiled import CompiledOrEager
from robossm_ros.models.encoders import FEATURE_SUFFIX, EncoderConfig, ObservationEncoder
from robossm_ros.models.longhorn_fused import warm_up as warm_up_fused
from robossm_ros.models.normalization import Normalizer

LOSSES = ("l1", "mse")
VARIANTS = {
    "icil": dict(use_prompts=True, use_language=False),  # the paper's RoboSSM / ICRT
    "icil-lang": dict(use_prompts=True, use_language=True),  # "w/ lang"
    "mtl": dict(use_prompts=False, use_language=True),  # MTL-SSM / MTL-TF: no prompts, language only
}
PREFILL_ENCODE_CHUNK = 512
"""Frames encoded at once during prefill: bounds the CNN's activation memory (~35 MB per chunk at 64 px)."""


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
        """Build from :meth:`to_dict` output. Raises ValueError naming ``source`` and any unknown/missing key."""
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
            enc = {**EncoderConfig.OPTIONAL, **enc}  # a checkpoint written before a field existed
        if not isinstance(enc, Mapping) or set(enc) != enc_names:
            got = sorted(enc) if isinstance(enc, Mapping) else type(enc).__name__
            raise ValueError(f"{source}: field 'encoder' must have keys {sorted(enc_names)}, got {got}")
        return cls(**{**d, "encoder": EncoderConfig(**enc)})

    @classmethod
    def from_name(cls, name: str, variant: str = "icil", **overrides) -> "PolicyConfig":
        """A named preset (see the subclass's PRESETS) for a variant in VARIANTS, with field overrides."""
        presets = getattr(cls, "PRESETS", {})
        if name not in presets:
            raise ValueError(f"unknown {cls.__name__} preset {name!r}; choose from {sorted(presets)}")
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {sorted(VARIANTS)}")
        kw = {**presets[name], **VARIANTS[variant], **overrides}
        if isinstance(kw.get("encoder"), Mapping):
            kw["encoder"] = EncoderConfig(**kw["encoder"])
        return cls(**kw)


@dataclass
class PolicyState:
    """What a policy carries between calls: the backbone's recurrent state plus the episode's conditioning."""

    backbone: Any
    """LonghornState or KVCache (both have ``clone()`` and ``steps``)."""
    language: torch.Tensor | None = None
    """(1, language_dim) embedding used at every step, for policies with language."""
    prompt_demos: int = 0
    prompt_steps: int = 0
    """Demonstrations / time steps folded in by prefill (after time dilation)."""

    @property
    def steps(self) -> int:
        """Time steps consumed so far: prompt plus control steps."""
        return self.backbone.steps

    def clone(self) -> "PolicyState":
        """An independent copy; stepping either never affects the other."""
        return PolicyState(self.backbone.clone(), self.language, self.prompt_demos, self.prompt_steps)


def dilate(episode: Episode, alpha: int) -> Episode:
    """Time dilation (paper Fig. 6): every frame of ``episode`` repeated ``alpha`` times."""
    if int(alpha) != alpha or alpha < 1:
        raise ValueError(f"time dilation alpha must be a positive integer, got {alpha}")
    rep = lambda a: np.repeat(a, int(alpha), axis=0)  # noqa: E731
    return Episode(rep(episode.agentview), rep(episode.wrist), rep(episode.joint_pos), rep(episode.gripper),
                   rep(episode.actions), rep(episode.stamps_ns), episode.info)


def _check_gamma(gamma: float) -> float:
    if not 0.0 < float(gamma) <= 1.0:
        raise ValueError(f"gamma (beta-scaling) must be in (0, 1], got {gamma}")
    return float(gamma)


class SequencePolicy(nn.Module):
    """Encoder -> causal backbone -> action head, with normalisation and the shared API. Subclasses set
    ``model_type`` (the architecture's name), ``mtl_name`` (the name of its multi-task baseline) and
    ``config_class``, and implement ``build_backbone(config) -> nn.Module``."""

    model_type = ""
    mtl_name = ""
    config_class = PolicyConfig

    def __init__(self, config: PolicyConfig):
        super().__init__()
        if not isinstance(config, self.config_class):
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        self.config = config
        self.encoder = ObservationEncoder(config.encoder, config.d_model, config.use_language)
        self.backbone = self.build_backbone(config)
        self.head = nn.Sequential(nn.Linear(config.d_model, config.d_model), nn.SiLU(),
                                  nn.Linear(config.d_model, ACTION_DIM))
        self.normalizer = Normalizer()
        self.compile_step = False  # torch.compile the encoder of a control step (see set_runtime)
        # the unbound function, so that a deepcopy of the policy encodes with its own weights
        self.compiled_embed = CompiledOrEager(_embed_step, "the observation encoder", dynamic=False)

    def build_backbone(self, config) -> nn.Module:  # pragma: no cover - every subclass defines it
        raise TypeError(f"{type(self).__name__} must define build_backbone(config): SequencePolicy is the "
                        "shared base of RoboSSMPolicy and ICRTPolicy, not a model")

    @property
    def name(self) -> str:
        """Display name: e.g. 'robossm', 'robossm-lang', 'mtl-ssm', 'icrt', 'mtl-tf'."""
        if not self.config.use_prompts:
            return self.mtl_name
        return self.model_type + ("-lang" if self.config.use_language else "")

    # ------------------------------------------------------------------ normalisation

    def set_normalization(self, stats: Mapping) -> None:
        """Set proprio/action mean and std (see :mod:`robossm_ros.models.normalization`). Raises ValueError if
        malformed."""
        self.normalizer.set(stats)

    def normalization_stats(self) -> dict:
        return self.normalizer.stats()

    # ------------------------------------------------------------------ training

    def _check_batch(self, batch: Mapping, need_actions: bool) -> tuple[int, int]:
        if not isinstance(batch, Mapping):
            raise ValueError(f"batch must be a dict of tensors, got {type(batch).__name__}")
        S = self.config.encoder.image_size
        if any(f"{cam}{FEATURE_SUFFIX}" in batch for cam in CAMERAS):  # frozen-encoder training (features)
            F_ = self.config.encoder.camera_feat
            spec = {f"{cam}{FEATURE_SUFFIX}": (None, (F_,)) for cam in CAMERAS}
        else:
            spec = {"agentview": (torch.uint8, (S, S, 3)), "wrist": (torch.uint8, (S, S, 3))}
        spec["proprio"] = (None, (PROPRIO_DIM,))
        if need_actions:
            spec.update(actions=(None, (ACTION_DIM,)), mask=(torch.bool, ()))
        B = T = None
        for key, (dtype, tail) in spec.items():
            if key not in batch:
                raise ValueError(f"batch: missing field {key!r}")
            v = batch[key]
            if not isinstance(v, torch.Tensor):
                raise ValueError(f"batch[{key!r}] must be a torch.Tensor, got {type(v).__name__}")
            if B is None and v.dim() >= 2:
                B, T = v.shape[:2]
            want = (B, T, *tail)
            if tuple(v.shape) != want:
                raise ValueError(f"batch[{key!r}] must have shape (B, T{''.join(f', {d}' for d in tail)}) = "
                                 f"{want}, got {tuple(v.shape)}")
            if dtype is not None and v.dtype != dtype:
                raise ValueError(f"batch[{key!r}] must be {dtype}, got {v.dtype}")
            if dtype is None:
                if not v.is_floating_point():
                    raise ValueError(f"batch[{key!r}] must be floating point, got {v.dtype}")
                if not bool(torch.isfinite(v).all()):
                    raise ValueError(f"batch[{key!r}] contains NaN or inf")
        if T == 0:
            raise ValueError("batch: sequences have no time steps (T = 0)")
        if need_actions:
            m = batch["mask"]
            if not bool(m.any(1).all()):
                raise ValueError("batch['mask']: every sequence needs at least one valid (True) step")
            if bool((m[:, 1:] & ~m[:, :-1]).any()):
                raise ValueError("batch['mask']: padding (False) must be at the end of each sequence "
                                 "(a causal model lets earlier padding leak into later steps)")
        self._check_language(batch.get("language"), B, "batch['language']")
        return B, T

    def _check_language(self, language, batch: int, field_name: str):
        if not self.config.use_language:
            return
        dim = self.config.encoder.language_dim
        if language is None:
            raise ValueError(f"{field_name}: this {self.name} policy uses language; give a ({batch}, {dim}) "
                             "sentence embedding")
        language = torch.as_tensor(language)
        if tuple(language.shape) != (batch, dim) or not language.is_floating_point():
            raise ValueError(f"{field_name} must be a float ({batch}, {dim}) embedding, got "
                             f"{language.dtype} {tuple(language.shape)}")
        if not bool(torch.isfinite(language).all()):
            raise ValueError(f"{field_name} contains NaN or inf")

    def _embed(self, agentview, wrist, proprio, language, chunk: int | None = None) -> torch.Tensor:
        """(B, T, ...) raw observations -> (B, T, d_model), optionally encoding ``chunk`` frames at a time."""
        B, T = proprio.shape[:2]
        p = self.normalizer.proprio(proprio)
        lang = None if not self.config.use_language else torch.as_tensor(language, device=p.device)
        if chunk is None or T <= chunk:
            return self.encoder({"agentview": agentview, "wrist": wrist}, p, lang)
        return torch.cat([self.encoder({"agentview": agentview[:, i:i + chunk], "wrist": wrist[:, i:i + chunk]},
                                       p[:, i:i + chunk], lang) for i in range(0, T, chunk)], dim=1)

    def embed_features(self, camera_features: Mapping[str, torch.Tensor], proprio, language) -> torch.Tensor:
        """(B, T, d_model) from precomputed camera features (B, T, camera_feat) per camera (the output of
        ``encoder.cameras[cam]`` on that camera's frames), raw proprio and language: the encoder with its
        camera CNNs skipped. Equal to :meth:`_embed` on the frames the features were computed from."""
        p = self.normalizer.proprio(proprio)
        lang = None if not self.config.use_language else torch.as_tensor(language, device=p.device)
        return self.encoder.fuse_features(camera_features, p, lang)

    def forward(self, batch: Mapping, aux=None) -> tuple[torch.Tensor, dict]:
        """Training loss on every valid step of prompt demos + query demo concatenated in time.

        Args:
            batch: "agentview", "wrist" (B, T, H, W, 3) uint8 (or, instead, "agentview_feat", "wrist_feat"
                (B, T, camera_feat) float camera features, see :meth:`embed_features`); "proprio" (B, T, 9) float; "actions" (B, T, 7)
                float (raw); "mask" (B, T) bool, False = trailing padding (no loss); "language" (B, 384)
                float when the policy uses language.
            aux: a training-only term ``aux(h, batch) -> (loss, metrics)`` on the per-frame embedding h
                (B, T, d_model), added to the loss (e.g. robossm_ros.train.auxiliary.ObjectPositionHead); None = off.

        Returns:
            (loss, metrics): scalar loss tensor (the config's L1 or MSE on normalised actions, plus ``aux``'s
            term); metrics dict of floats: loss, l1, mse (normalised units, actions only), valid_steps, and
            ``aux``'s metrics.

        Raises:
            ValueError: naming the field with a wrong shape/dtype, NaN/inf, or a bad mask.
        """
        self._check_batch(batch, need_actions=True)
        if f"{CAMERAS[0]}{FEATURE_SUFFIX}" in batch:
            h = self.embed_features({cam: batch[f"{cam}{FEATURE_SUFFIX}"] for cam in CAMERAS}, batch["proprio"],
                                    batch.get("language"))
        else:
            h = self._embed(batch["agentview"], batch["wrist"], batch["proprio"], batch.get("language"))
        feats, _ = self.backbone(h, None, 1.0, return_state=False)
        pred = self.head(feats)  # (B, T, 7) normalised actions
        pred = pred.to(torch.promote_types(pred.dtype, torch.float32))  # loss in >= fp32 even under autocast
        target = self.normalizer.actions(batch["actions"]).to(pred.dtype)
        m = batch["mask"].unsqueeze(-1).to(pred.dtype)  # (B, T, 1)
        n = m.sum() * ACTION_DIM
        err = pred - target
        l1 = (err.abs() * m).sum() / n
        mse = (err.square() * m).sum() / n
        loss = l1 if self.config.loss == "l1" else mse
        metrics = {"loss": float(loss.detach()), "l1": float(l1.detach()), "mse": float(mse.detach()),
                   "valid_steps": int(batch["mask"].sum())}
        if aux is not None:
            aux_loss, aux_metrics = aux(h, batch)
            loss = loss + aux_loss.to(loss.dtype)
            metrics.update(aux_metrics)
        return loss, metrics

    def embed(self, batch: Mapping) -> torch.Tensor:
        """Per-frame embedding (B, T, d_model) of "agentview", "wrist", "proprio" (and "language" if used):
        the observation encoder alone, before the backbone (what frame-level encoder training fits)."""
        self._check_batch(batch, need_actions=False)
        return self._embed(batch["agentview"], batch["wrist"], batch["proprio"], batch.get("language"))

    def encode(self, batch: Mapping) -> torch.Tensor:
        """Per-step latent features: the backbone's output (B, T, d_model) before the action head.

        ``batch`` needs "agentview", "wrist", "proprio" (and "language" if used). Because the backbone is
        causal, encoding prompt + a recorded rollout offline gives the features the policy had online.
        """
        self._check_batch(batch, need_actions=False)
        h = self._embed(batch["agentview"], batch["wrist"], batch["proprio"], batch.get("language"))
        return self.backbone(h, None, 1.0, return_state=False)[0]

    # ------------------------------------------------------------------ inference

    def _param(self) -> torch.Tensor:
        return self.head[0].weight

    def initial_state(self, language=None) -> PolicyState:
        """The state before any prompt: what MTL policies start every episode from.

        Args:
            language: (384,) or (1, 384) task embedding; required iff the policy uses language, else ignored.
        """
        lang = None
        if self.config.use_language:
            if language is not None:
                language = torch.as_tensor(np.asarray(language, dtype=np.float64)).reshape(1, -1)
            self._check_language(language, 1, "language")
            lang = language.to(self._param())
        return PolicyState(self.backbone.initial_state(1), lang)

    def _episode_tensors(self, ep: Episode, source: str):
        ep.validate(source)
        S = self.config.encoder.image_size
        if ep.image_size != (S, S):
            raise ValueError(f"{source}: images are {ep.image_size[0]}x{ep.image_size[1]}, this policy expects "
                             f"{S}x{S} (encoder.image_size)")
        proprio = ep.proprio
        if not np.all(np.isfinite(proprio)):
            raise ValueError(f"{source}: joint_pos/gripper contain NaN or inf")
        dev = self._param().device
        return (torch.from_numpy(np.ascontiguousarray(ep.agentview)).to(dev)[None],
                torch.from_numpy(np.ascontiguousarray(ep.wrist)).to(dev)[None],
                torch.from_numpy(proprio).to(dev)[None])

    @torch.no_grad()
    def prefill(self, prompt: Sequence[Episode], gamma: float = 1.0, state: PolicyState | None = None,
                time_dilation: int = 1, language=None) -> PolicyState:
        """Fold prompt demonstrations (observations only) into a state.

        Args:
            prompt: demonstrations of the task, in order. Must be non-empty for prompted policies and empty for
                MTL policies (they were trained without prompts).
            gamma: beta-scaling in (0, 1] used while folding the prompt in (Longhorn; ICRT accepts only 1).
            state: continue from this state (e.g. add demos to an existing prompt); None starts afresh.
                It is not modified.
            time_dilation: repeat every prompt frame this many times (paper Fig. 6); 1 = off.
            language: task embedding for policies with language (ignored when continuing from ``state``).

        Returns:
            A new state. Raises ValueError for an empty/forbidden prompt or a malformed episode (naming it).
        """
        gamma = _check_gamma(gamma)
        if int(time_dilation) != time_dilation or time_dilation < 1:
            raise ValueError(f"time_dilation must be a positive integer, got {time_dilation}")
        prompt = list(prompt)
        if not self.config.use_prompts:
            if prompt:
                raise ValueError(f"prompt: this {self.name} policy was trained without prompt demonstrations; "
                                 "pass an empty list (it is conditioned on language only)")
            return state.clone() if state is not None else self.initial_state(language)
        if not prompt:
            raise ValueError("prompt: empty list; give at least one demonstration Episode")
        state = state if state is not None else self.initial_state(language)
        embs = []
        for i, ep in enumerate(prompt):
            if not isinstance(ep, Episode):
                raise ValueError(f"prompt[{i}] must be an Episode, got {type(ep).__name__}")
            av, wr, pr = self._episode_tensors(ep, f"prompt[{i}]")
            embs.append(self._embed(av, wr, pr, state.language, chunk=PREFILL_ENCODE_CHUNK))
        h = torch.cat(embs, dim=1)  # (1, P, d_model)
        if time_dilation > 1:  # the encoder is per frame: repeating embeddings == repeating frames
            h = h.repeat_interleave(int(time_dilation), dim=1)
        _, bb = self.backbone(h, state.backbone, gamma, return_state=True)
        return PolicyState(bb, state.language, state.prompt_demos + len(prompt), state.prompt_steps + h.shape[1])

    def _obs_tensors(self, obs: Mapping):
        if not isinstance(obs, Mapping):
            raise ValueError(f"obs must be a dict with {CAMERAS} and 'proprio', got {type(obs).__name__}")
        S = self.config.encoder.image_size
        dev = self._param().device
        out = []
        for cam in CAMERAS:
            if cam not in obs:
                raise ValueError(f"obs: missing field {cam!r}")
            img = np.asarray(obs[cam])
            if img.dtype != np.uint8 or img.shape != (S, S, 3):
                raise ValueError(f"obs[{cam!r}] must be uint8 ({S}, {S}, 3), got {img.dtype} {img.shape}")
            out.append(torch.from_numpy(np.ascontiguousarray(img)).to(dev).view(1, 1, S, S, 3))
        if "proprio" not in obs:
            raise ValueError("obs: missing field 'proprio'")
        p = np.asarray(obs["proprio"], dtype=np.float64)
        if p.shape != (PROPRIO_DIM,):
            raise ValueError(f"obs['proprio'] must have shape ({PROPRIO_DIM},) (7 joints + 2 gripper), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"obs['proprio'] contains NaN or inf: {p.tolist()}")
        out.append(torch.from_numpy(p).to(dev).view(1, 1, PROPRIO_DIM))
        return out

    @torch.no_grad()
    def step(self, obs: Mapping, state: PolicyState, gamma: float = 1.0) -> tuple[np.ndarray, PolicyState]:
        """One control step.

        Args:
            obs: {"agentview": (H, W, 3) uint8, "wrist": (H, W, 3) uint8, "proprio": (9,) float}.
            state: from :meth:`prefill`, :meth:`initial_state` or a previous step; not modified.
            gamma: beta-scaling in (0, 1] for this step.

        Returns:
            (action, new_state): the raw 7-D action (float64, OSC delta pose + gripper) and the next state.

        Raises:
            ValueError: naming the observation field that is missing, mis-shaped or not finite.
        """
        gamma = _check_gamma(gamma)
        if not isinstance(state, PolicyState):
            raise ValueError(f"state must be a PolicyState (from prefill/initial_state), got {type(state).__name__}")
        av, wr, pr = self._obs_tensors(obs)
        h = self._step_embed(av, wr, pr, state.language)  # (1, 1, d_model)
        feats, bb = self.backbone(h, state.backbone, gamma, return_state=True)
        action = self.normalizer.unnormalize_actions(self.head(feats)[0, 0])
        return action.double().cpu().numpy(), PolicyState(bb, state.language, state.prompt_demos, state.prompt_steps)

    @torch.no_grad()
    def predict_actions(self, episode: Episode, state: PolicyState, gamma: float = 1.0) -> np.ndarray:
        """The actions the policy predicts at every step of a recorded ``episode``, continuing from ``state``.

        Teacher-forced on the recorded observations (what the policy would answer at each step had it seen
        exactly those), in one parallel pass: the same as calling :meth:`step` along the episode.

        Returns:
            (T, 7) float64 raw actions. Raises ValueError for a malformed episode or a bad state.
        """
        gamma = _check_gamma(gamma)
        if not isinstance(state, PolicyState):
            raise ValueError(f"state must be a PolicyState (from prefill/initial_state), got {type(state).__name__}")
        av, wr, pr = self._episode_tensors(episode, "episode")
        h = self._embed(av, wr, pr, state.language, chunk=PREFILL_ENCODE_CHUNK)
        feats, _ = self.backbone(h, state.backbone, gamma, return_state=True)
        pred = self.normalizer.unnormalize_actions(self.head(feats)[0])
        return pred.double().cpu().numpy()

    def num_parameters(self) -> dict[str, int]:
        count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
        return {"encoder": count(self.encoder), "backbone": count(self.backbone), "head": count(self.head),
                "total": count(self)}

    def _step_embed(self, av, wr, pr, language) -> torch.Tensor:
        """The control step's observation embedding: eager, or torch.compile'd with ``compile_step``."""
        if not self.compile_step:
            return self._embed(av, wr, pr, language)
        return self.compiled_embed(self, av, wr, pr, language)

    def warm_up_step(self, state: PolicyState | None = None, steps: int = 3) -> float:
        """Run a few control steps on blank observations (nothing is kept), so that a compiled step
        compiles now rather than on the first real observation. Returns the seconds it took."""
        t0 = time.perf_counter()
        S = self.config.encoder.image_size
        blank = np.zeros((S, S, 3), dtype=np.uint8)
        obs = {"agentview": blank, "wrist": blank, "proprio": np.zeros(PROPRIO_DIM)}
        s = state if state is not None else self.initial_state(
            np.zeros(self.config.encoder.language_dim, dtype=np.float32) if self.config.use_language else None)
        for _ in range(steps):
            _, s = self.step(obs, s)
        return time.perf_counter() - t0

    def warm_up(self) -> str:
        """Pay every first-call cost now (before a node reports ready); returns what was done.

        A fresh process's first prefill takes several times a warm one: the Longhorn kernels compile or load
        from numba's disk cache, and the CNN's and the scan's kernels are set up on first use; its first step
        likewise. This runs, on blank inputs (nothing is kept): the fused kernels' warm-up (RoboSSM, where
        numba is available), one prefill longer than an encoder chunk (prompted policies), and
        :meth:`warm_up_step` (which also compiles a ``compile_step`` control step).
        """
        t0 = time.perf_counter()
        done = []
        if self.model_type == "robossm":
            try:
                done.append("fused Longhorn kernels" if warm_up_fused() else "no fused kernels (numba unavailable)")
            except Exception as exc:  # noqa: BLE001 - a warm-up never stops a node: the scan falls back to blockwise
                done.append(f"fused Longhorn kernels failed to warm up ({type(exc).__name__}: {exc})")
        language = (np.zeros(self.config.encoder.language_dim, dtype=np.float32)
                    if self.config.use_language else None)
        if self.config.use_prompts:
            S = self.config.encoder.image_size
            T = PREFILL_ENCODE_CHUNK + 65  # a full encoder chunk, then a partial one; full and partial scan blocks
            blank = np.zeros((T, S, S, 3), dtype=np.uint8)
            ep = Episode(blank, blank, np.zeros((T, 7)), np.zeros((T, PROPRIO_DIM - 7)), np.zeros((T, ACTION_DIM)),
                         np.arange(T, dtype=np.int64), EpisodeInfo())
            self.prefill([ep], language=language)
            done.append(f"a {T}-step prefill")
        self.warm_up_step()
        done.append("3 control steps")
        return f"warmed up in {time.perf_counter() - t0:.2f} s: " + ", ".join(done)

    def set_runtime(self, **options) -> None:
        """Runtime settings that do not change results: ``compile_step`` compiles the control step's
        encoder (both models) and, for RoboSSM, its Longhorn step; the backbone's whole-sequence options
        (e.g. ``compile=True``) go to backbones that have them."""
        if "compile_step" in options:
            self.compile_step = bool(options["compile_step"])
        if hasattr(self.backbone, "set_runtime"):
            self.backbone.set_runtime(**options)


def _embed_step(policy: SequencePolicy, av, wr, pr, language) -> torch.Tensor:
    return policy._embed(av, wr, pr, language)


__all__ = ["PolicyConfig", "PolicyState", "SequencePolicy", "dilate",
           "VARIANTS", "LOSSES"]
