"""Training configuration: one dataclass, one CLI layer (robossm_ros/train/cli.py)."""
from __future__ import annotations

from dataclasses import dataclass, field

from robossm_ros.data.episode import IMAGE_SIZE, check_image_size
from robossm_ros.models.encoders import MAX_KEYPOINTS
from robossm_ros.models.registry import MODEL_NAMES, MTL_MODEL_TYPES

ENCODER_MODES = ("end_to_end", "frozen")
STAGES = ("policy", "encoder")
EARLIER_MODEL_NAMES = {"mtl_ssm": "mtl-ssm", "mtl_tf": "mtl-tf"}
"""``model`` values of earlier versions (scripts, saved run configs), still accepted: earlier name -> name."""


@dataclass
class TrainConfig:
    """Everything a training run depends on; saved beside its checkpoints as config.json.

    Attributes:
        stage: "policy" trains the policy on prompt + query sequences; "encoder" pre-trains the observation
            encoder alone on single frames to regress every object's position (robossm_ros/train/pretrain.py;
            the bags must record ``/object_poses``), for a later policy run's ``encoder_from``/``init_from``.
            In that stage an epoch is a pass over the training frames and ``batch_size`` counts frames.
        bags: demo bag directories (searched recursively for rosbag2 bags).
        out: run directory (checkpoints, log.csv, config.json); a run there is resumed.
        model: robossm | icrt | mtl-ssm | mtl-tf (MTL: no prompt, language-conditioned; see
            robossm_ros.models.registry). The earlier spellings mtl_ssm, mtl_tf are read as mtl-ssm, mtl-tf.
        size: model size preset: "cpu" (trains in hours on 2 cores) or "paper" (4 x 512).
        tasks: training tasks; empty = every task found in the bags.
        image_size: camera image side in pixels; bags must match.
        keypoints: spatial-softmax keypoints per camera added to the CNN's grid features
            (``EncoderConfig.keypoints``; 0 = the paper's encoder).
        prompt_demos: N_train, demonstrations before the query in each sample (paper: 2 in Fig. 3).
        language: feed the task instruction embedding (the `w/ lang` and MTL variants).
        val_demos: demonstrations per training task held out as validation queries.
        epochs: passes over the training queries (paper: 200).
        batch_size: samples per optimiser step, summed over DDP ranks (paper: 4).
        lr, lr_min: cosine schedule from lr to lr_min over all steps (paper: 1e-4 -> 1e-5).
        weight_decay, betas: AdamW (paper: 1e-4, (0.9, 0.999)).
        grad_clip: clip the global gradient norm to this before each step (0 = off).
        augment: colour jitter + random masks (paper augmentation) on training samples.
        val_every: epochs between validation passes; ckpt_every: epochs between checkpoints.
        max_batches: cap on optimiser steps per epoch (0 = no cap; for smoke tests).
        device: cpu or cuda; threads: torch intra-op threads (0 = every core of the machine).
        encoder: "end_to_end" trains the camera CNNs with the rest; "frozen" keeps them fixed (from
            ``encoder_from``) and trains from camera features computed once (robossm_ros/train/features.py),
            ``feature_copies`` augmented copies per demo. Checkpoints hold the whole policy either way.
        encoder_from: checkpoint (directory or ``pretrained:NAME``) whose camera CNNs a frozen run uses;
            empty = the run's own initialisation.
        init_from: checkpoint whose whole policy (every weight, cameras included) starts the run, e.g. an
            end-to-end phase after a frozen one; the model type and sizes must match. The normalisation
            statistics are this run's own (from its training episodes). Empty = a fresh initialisation.
        aux_objects: weight of a training-only auxiliary loss that regresses every object's world position
            from each frame's embedding (robossm_ros/train/auxiliary.py; the bags must record ``/object_poses``);
            0 = off. Never a policy input: the checkpoint serves exactly as without it.
        seed: base seed of sampling, augmentation and initialisation.
        cache_dir: training cache location (default: <out>/../cache/<image_size>px).
    """

    stage: str = "policy"
    bags: list[str] = field(default_factory=list)
    out: str = "runs/robossm"
    model: str = "robossm"
    size: str = "cpu"
    tasks: list[str] = field(default_factory=list)
    image_size: int = IMAGE_SIZE
    keypoints: int = 0
    prompt_demos: int = 2
    language: bool = False
    val_demos: int = 2
    epochs: int = 20
    batch_size: int = 4
    lr: float = 1e-4
    lr_min: float = 1e-5
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 1.0
    augment: bool = True
    val_every: int = 1
    ckpt_every: int = 1
    max_batches: int = 0
    device: str = "cpu"
    threads: int = 0
    seed: int = 0
    cache_dir: str = ""
    encoder: str = "end_to_end"
    encoder_from: str = ""
    init_from: str = ""
    aux_objects: float = 0.0
    feature_copies: int = 4

    def __post_init__(self):
        self.model = EARLIER_MODEL_NAMES.get(self.model, self.model)
        if self.model not in MODEL_NAMES:
            raise ValueError(f"model={self.model!r}: expected one of {MODEL_NAMES}")
        if self.model in MTL_MODEL_TYPES:
            self.language, self.prompt_demos = True, 0
        elif self.prompt_demos < 1:
            raise ValueError(f"prompt_demos={self.prompt_demos}: an ICIL model needs at least 1 prompt demo")
        if self.batch_size < 1 or self.epochs < 1:
            raise ValueError(f"batch_size={self.batch_size}, epochs={self.epochs}: both must be >= 1")
        if not 0 < self.lr_min <= self.lr:
            raise ValueError(f"lr={self.lr}, lr_min={self.lr_min}: need 0 < lr_min <= lr")
        check_image_size(self.image_size)
        if not 0 <= self.keypoints <= MAX_KEYPOINTS:
            raise ValueError(f"keypoints={self.keypoints}: expected 0 (off) to {MAX_KEYPOINTS}")
        self.betas = tuple(self.betas)
        if self.stage not in STAGES:
            raise ValueError(f"stage={self.stage!r}: expected one of {STAGES}")
        if self.encoder not in ENCODER_MODES:
            raise ValueError(f"encoder={self.encoder!r}: expected one of {ENCODER_MODES}")
        if self.feature_copies < 0:
            raise ValueError(f"feature_copies={self.feature_copies}: expected >= 0")
        if self.threads < 0:
            raise ValueError(f"threads={self.threads}: expected >= 0 (0 = every core)")
        if self.aux_objects < 0:
            raise ValueError(f"aux_objects={self.aux_objects}: expected >= 0 (0 = off)")
        if self.grad_clip < 0:
            raise ValueError(f"grad_clip={self.grad_clip}: expected >= 0 (0 = off)")

    @property
    def model_type(self) -> str:
        """The architecture of ``model`` (what its checkpoints record as ``model_type``)."""
        return MTL_MODEL_TYPES.get(self.model, self.model)

    @property
    def variant(self) -> str:
        """The conditioning of ``model``: a key of robossm_ros.models.policy_config.VARIANTS."""
        if self.model in MTL_MODEL_TYPES:
            return "mtl"
        return "icil-lang" if self.language else "icil"
