"""The policy API every model shares (RoboSSM, ICRT, and their MTL variants).

A policy is observation encoder -> causal sequence backbone -> action head. The backbone (Longhorn stack
or Transformer) offers ``forward(h, state, gamma, return_state) -> (features, state)`` and
``initial_state(batch)``; the policy around it offers:

- ``forward(batch) -> (loss, metrics)`` for training on prompt demos + query demo concatenated in time;
- ``prefill(prompt) -> state`` folds demonstrations into a recurrent state (or extends a state with more);
- ``step(obs, state) -> (action, state)`` one control step, raw observation in, raw 7-D action out;
- ``encode(batch)`` per-step latent features (for latent t-SNE plots).

This module holds the state and that sequence core; beside it are the config (:mod:`policy_config`), the
checks of what callers give (:mod:`policy_inputs`), the observation encoding (:mod:`policy_encoding`), the
training loss (:mod:`policy_loss`) and the warm-up (:mod:`policy_warmup`).

State semantics: ``step`` and ``prefill`` never modify the state they are given; they return a new one.
So one prefilled prompt state can start any number of episodes (``state.clone()`` makes an explicit
independent copy; for the Transformer the KV cache is shared copy-on-write, so keeping old states is safe).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from robossm_ros.data.episode import ACTION_DIM, Episode
from robossm_ros.models import policy_encoding, policy_warmup
from robossm_ros.models.compiled import CompiledOrEager
from robossm_ros.models.encoders import ObservationEncoder
from robossm_ros.models.linear import Linear
from robossm_ros.models.longhorn_fused import warm_up as warm_up_fused
from robossm_ros.models.normalization import Normalizer
from robossm_ros.models.policy_config import VARIANTS, PolicyConfig
from robossm_ros.models.policy_encoding import PREFILL_ENCODE_CHUNK, embed_batch
from robossm_ros.models.policy_inputs import (check_batch, check_gamma, check_language, check_repeats,
                                              episode_tensors, observation_tensors)
from robossm_ros.models.policy_loss import action_loss
from robossm_ros.models.policy_warmup import WARM_UP_CONTROL_STEPS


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


def check_state(state) -> PolicyState:
    """``state`` itself. Raises ValueError unless it is a PolicyState."""
    if not isinstance(state, PolicyState):
        raise ValueError(f"state must be a PolicyState (from prefill/initial_state), got {type(state).__name__}")
    return state


def dilate(episode: Episode, alpha: int) -> Episode:
    """Time dilation (paper Fig. 6): every frame of ``episode`` repeated ``alpha`` times."""
    alpha = check_repeats(alpha, "time dilation alpha")
    rep = lambda a: np.repeat(a, alpha, axis=0)  # noqa: E731
    return Episode(rep(episode.agentview), rep(episode.wrist), rep(episode.joint_pos), rep(episode.gripper),
                   rep(episode.actions), rep(episode.stamps_ns), episode.info)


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
        self.head = nn.Sequential(Linear(config.d_model, config.d_model), nn.SiLU(),
                                  Linear(config.d_model, ACTION_DIM))
        self.normalizer = Normalizer()
        self.compile_step = False  # torch.compile the encoder of a control step (see set_runtime)
        self.test_gamma = 1.0  # the beta-scaling it is served at by default (a checkpoint's extra.test_gamma)
        # the unbound function, so that a deepcopy of the policy encodes with its own weights
        self.compiled_embed = CompiledOrEager(policy_encoding.embed_frames, "the observation encoder", dynamic=False)

    def build_backbone(self, config) -> nn.Module:  # pragma: no cover - every subclass defines it
        raise TypeError(f"{type(self).__name__} must define build_backbone(config): SequencePolicy is the "
                        "shared base of RoboSSMPolicy and ICRTPolicy, not a model")

    @property
    def name(self) -> str:
        """Display name: e.g. 'robossm', 'robossm-lang', 'mtl-ssm', 'icrt', 'mtl-tf'."""
        if not self.config.use_prompts:
            return self.mtl_name
        return self.model_type + ("-lang" if self.config.use_language else "")

    def _param(self) -> torch.Tensor:
        """A weight of the policy: its device and dtype are the policy's."""
        return self.head[0].weight

    # ------------------------------------------------------------------ normalisation and encoding

    def set_normalization(self, stats: Mapping) -> None:
        """Set proprio/action mean and std (see :mod:`robossm_ros.models.normalization`). Raises ValueError if
        malformed."""
        self.normalizer.set(stats)

    def normalization_stats(self) -> dict:
        return self.normalizer.stats()

    def embed_frames(self, agentview, wrist, proprio, language, chunk: int | None = None) -> torch.Tensor:
        """(B, T, ...) raw observations -> (B, T, d_model), unchecked; see
        :func:`~robossm_ros.models.policy_encoding.embed_frames`."""
        return policy_encoding.embed_frames(self.encoder, self.normalizer, agentview, wrist, proprio, language, chunk)

    def embed_features(self, camera_features: Mapping[str, torch.Tensor], proprio, language) -> torch.Tensor:
        """(B, T, d_model) from precomputed camera features (B, T, camera_feat) per camera (the output of
        ``encoder.cameras[cam]`` on that camera's frames), raw proprio and language: the encoder with its
        camera CNNs skipped. Equal to :meth:`embed_frames` on the frames the features were computed from."""
        return policy_encoding.embed_features(self.encoder, self.normalizer, camera_features, proprio, language)

    def embed(self, batch: Mapping) -> torch.Tensor:
        """Per-frame embedding (B, T, d_model) of "agentview", "wrist", "proprio" (and "language" if used):
        the observation encoder alone, before the backbone (what frame-level encoder training fits)."""
        check_batch(batch, self.config, self.name, need_actions=False)
        return self.embed_frames(batch["agentview"], batch["wrist"], batch["proprio"], batch.get("language"))

    # ------------------------------------------------------------------ training

    def forward(self, batch: Mapping, aux=None) -> tuple[torch.Tensor, dict]:
        """Training loss on every valid step of prompt demos + query demo concatenated in time.

        Args:
            batch: "agentview", "wrist" (B, T, H, W, 3) uint8 (or, instead, "agentview_feat", "wrist_feat"
                (B, T, camera_feat) float camera features, see :meth:`embed_features`); "proprio" (B, T, 9)
                float; "actions" (B, T, 7) float (raw); "mask" (B, T) bool, False = trailing padding (no
                loss); "language" (B, 384) float when the policy uses language.
            aux: a training-only term ``aux(h, batch) -> (loss, metrics)`` on the per-frame embedding h
                (B, T, d_model), added to the loss (e.g. robossm_ros.train.auxiliary.ObjectPositionHead);
                None = off.

        Returns:
            (loss, metrics): scalar loss tensor (the config's L1 or MSE on normalised actions, plus ``aux``'s
            term); metrics dict of floats: loss, l1, mse (normalised units, actions only), valid_steps, and
            ``aux``'s metrics.

        Raises:
            ValueError: naming the field with a wrong shape/dtype, NaN/inf, or a bad mask.
        """
        check_batch(batch, self.config, self.name, need_actions=True)
        h = embed_batch(self.encoder, self.normalizer, batch)  # (B, T, d_model)
        feats, _ = self.backbone(h, None, 1.0, return_state=False)
        pred = self.head(feats)  # (B, T, 7) normalised actions
        loss, metrics = action_loss(pred, self.normalizer.actions(batch["actions"]), batch["mask"],
                                    self.config.loss)
        if aux is not None:
            aux_loss, aux_metrics = aux(h, batch)
            loss = loss + aux_loss.to(loss.dtype)
            metrics.update(aux_metrics)
        return loss, metrics

    def encode(self, batch: Mapping) -> torch.Tensor:
        """Per-step latent features: the backbone's output (B, T, d_model) before the action head.

        ``batch`` needs "agentview", "wrist", "proprio" (and "language" if used). Because the backbone is
        causal, encoding prompt + a recorded rollout offline gives the features the policy had online.
        """
        check_batch(batch, self.config, self.name, need_actions=False)
        h = self.embed_frames(batch["agentview"], batch["wrist"], batch["proprio"], batch.get("language"))
        return self.backbone(h, None, 1.0, return_state=False)[0]

    # ------------------------------------------------------------------ inference

    def initial_state(self, language=None) -> PolicyState:
        """The state before any prompt: what MTL policies start every episode from.

        Args:
            language: (384,) or (1, 384) task embedding; required iff the policy uses language, else ignored.

        Raises:
            ValueError: a missing, mis-shaped or non-finite embedding for a policy with language.
        """
        lang = None
        if self.config.use_language:
            if language is not None:
                language = torch.as_tensor(np.asarray(language, dtype=np.float64)).reshape(1, -1)
            check_language(language, 1, self.config.encoder.language_dim, "language", self.name)
            lang = language.to(self._param())
        return PolicyState(self.backbone.initial_state(1), lang)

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
        gamma = check_gamma(gamma)
        time_dilation = check_repeats(time_dilation, "time_dilation")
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
            av, wr, pr = episode_tensors(ep, self.config.encoder.image_size, self._param().device, f"prompt[{i}]")
            embs.append(self.embed_frames(av, wr, pr, state.language, chunk=PREFILL_ENCODE_CHUNK))
        h = torch.cat(embs, dim=1)  # (1, P, d_model)
        if time_dilation > 1:  # the encoder is per frame: repeating embeddings == repeating frames
            h = h.repeat_interleave(time_dilation, dim=1)
        _, bb = self.backbone(h, state.backbone, gamma, return_state=True)
        return PolicyState(bb, state.language, state.prompt_demos + len(prompt), state.prompt_steps + h.shape[1])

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
        gamma = check_gamma(gamma)
        check_state(state)
        av, wr, pr = observation_tensors(obs, self.config.encoder.image_size, self._param().device)
        h = self._step_embed(av, wr, pr, state.language)  # (1, 1, d_model)
        feats, bb = self.backbone(h, state.backbone, gamma, return_state=True)
        action = self.normalizer.unnormalize_actions(self.head(feats)[0, 0])
        return action.double().cpu().numpy(), PolicyState(bb, state.language, state.prompt_demos, state.prompt_steps)

    def _step_embed(self, av, wr, pr, language) -> torch.Tensor:
        """The control step's observation embedding: eager, or torch.compile'd with ``compile_step``."""
        if not self.compile_step:
            return self.embed_frames(av, wr, pr, language)
        return self.compiled_embed(self.encoder, self.normalizer, av, wr, pr, language)

    @torch.no_grad()
    def predict_actions(self, episode: Episode, state: PolicyState, gamma: float = 1.0) -> np.ndarray:
        """The actions the policy predicts at every step of a recorded ``episode``, continuing from ``state``.

        Teacher-forced on the recorded observations (what the policy would answer at each step had it seen
        exactly those), in one parallel pass: the same as calling :meth:`step` along the episode.

        Returns:
            (T, 7) float64 raw actions. Raises ValueError for a malformed episode or a bad state.
        """
        gamma = check_gamma(gamma)
        check_state(state)
        av, wr, pr = episode_tensors(episode, self.config.encoder.image_size, self._param().device, "episode")
        h = self.embed_frames(av, wr, pr, state.language, chunk=PREFILL_ENCODE_CHUNK)
        feats, _ = self.backbone(h, state.backbone, gamma, return_state=True)
        pred = self.normalizer.unnormalize_actions(self.head(feats)[0])
        return pred.double().cpu().numpy()

    # ------------------------------------------------------------------ runtime

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts of the encoder, the backbone, the head and the whole policy."""
        count = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
        return {"encoder": count(self.encoder), "backbone": count(self.backbone), "head": count(self.head),
                "total": count(self)}

    def set_runtime(self, **options) -> None:
        """Runtime settings that do not change results: ``compile_step`` compiles the control step's
        encoder (both models) and, for RoboSSM, its Longhorn step; the backbone's whole-sequence options
        (e.g. ``compile=True``) go to backbones that have them."""
        if "compile_step" in options:
            self.compile_step = bool(options["compile_step"])
        if hasattr(self.backbone, "set_runtime"):
            self.backbone.set_runtime(**options)

    def warm_up_step(self, state: PolicyState | None = None, steps: int = WARM_UP_CONTROL_STEPS) -> float:
        """Run a few control steps on blank observations (nothing is kept), so that a compiled step
        compiles now rather than on the first real observation. Returns the seconds it took."""
        return policy_warmup.warm_up_step(self, state, steps)

    def warm_up(self) -> str:
        """Pay every first-call cost now (before a node reports ready); returns what was done.

        Runs, on blank inputs: the fused kernels' warm-up (RoboSSM, where numba is available), one prefill
        longer than an encoder chunk (prompted policies), and :meth:`warm_up_step` (which also compiles a
        ``compile_step`` control step); see :func:`robossm_ros.models.policy_warmup.warm_up`.
        """
        return policy_warmup.warm_up(self, warm_up_fused if self.model_type == "robossm" else None)


# PolicyConfig and VARIANTS live in policy_config; this module is the import path of the whole policy API.
__all__ = ["PolicyConfig", "PolicyState", "SequencePolicy", "VARIANTS", "check_state", "dilate"]
