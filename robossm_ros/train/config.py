"""Training configuration: one dataclass; ``robossm train`` derives its options from it (robossm_ros/config.py)."""
from __future__ import annotations

from dataclasses import dataclass

from robossm_ros.config import FieldError, check_fields, option
from robossm_ros.data.episode import IMAGE_SIZE, IMAGE_SIZE_RANGE
from robossm_ros.models.encoders import MAX_KEYPOINTS
from robossm_ros.models.registry import MODEL_NAMES, MTL_MODEL_TYPES

ENCODER_MODES = ("end_to_end", "frozen")
STAGES = ("policy", "encoder")
OBJECT_TARGETS = ("named", "set")
EARLIER_MODEL_NAMES = {"mtl_ssm": "mtl-ssm", "mtl_tf": "mtl-tf"}
"""``model`` values of earlier versions (scripts, saved run configs), still accepted: earlier name -> name."""


@dataclass
class TrainConfig:
    """Everything a training run depends on; saved beside its checkpoints as config.json.

    Each field's help says what it is and which values it takes; the paper's values are cited there.
    """

    stage: str = option(
        "policy", choices=STAGES,
        help="policy: the policy on prompt + query sequences; encoder: the observation encoder alone on single "
             "frames, regressing every object's position (the bags must record /object_poses; an epoch is then a "
             "pass over the training frames and --batch-size counts frames), for a later --encoder-from/--init-from")
    bags: list[str] = option([], help="demo bag directories (searched recursively for rosbag2 bags)")
    out: str = option("runs/robossm", help="run directory (checkpoints, log.csv, config.json); a run there is resumed")
    model: str = option("robossm", help=f"one of {', '.join(MODEL_NAMES)} (MTL: no prompt, language-conditioned); "
                                        f"the earlier spellings {', '.join(EARLIER_MODEL_NAMES)} are read as "
                                        f"{', '.join(EARLIER_MODEL_NAMES.values())}")
    size: str = option("cpu", help="model size preset: cpu (trains in hours on 2 cores) or paper (4 x 512)")
    tasks: list[str] = option([], help="training tasks (default: the --suite's train split, or every task in the bags)")
    image_size: int = option(IMAGE_SIZE, range=IMAGE_SIZE_RANGE, help="camera image side in pixels; bags must match")
    keypoints: int = option(0, range=(0, MAX_KEYPOINTS),
                            help="spatial-softmax keypoints per camera added to the CNN's grid features "
                                 "(0 = the paper's encoder)")
    prompt_demos: int = option(2, help="N_train: demonstrations before the query in each sample (paper: 2 in Fig. 3; "
                                       "MTL models: 0)")
    prompt_demos_max: int = option(0, range=(0, None),
                                   help="varied prompt lengths: each training sample draws its N_train uniformly from "
                                        "prompt_demos..this (at most the query's task's other demos); validation keeps "
                                        "prompt_demos (0 = every sample prompt_demos)")
    language: bool = option(False, help="feed the task instruction embedding (the `w/ lang` and MTL variants)")
    val_demos: int = option(2, range=(0, None), help="demonstrations per training task held out as validation queries")
    epochs: int = option(20, range=(1, None), help="passes over the training queries (paper: 200)")
    batch_size: int = option(4, range=(1, None), help="samples per optimiser step, summed over DDP ranks (paper: 4)")
    lr: float = option(1e-4, help="peak learning rate of the cosine schedule (paper: 1e-4)")
    lr_min: float = option(1e-5, help="learning rate at the end of the cosine schedule (paper: 1e-5)")
    weight_decay: float = option(1e-4, range=(0, None), help="AdamW weight decay (paper: 1e-4)")
    betas: tuple[float, float] = option((0.9, 0.999), help="AdamW betas (paper: 0.9 0.999)")
    grad_clip: float = option(1.0, range=(0, None),
                              help="clip the global gradient norm to this before each step (0 = off)")
    augment: bool = option(True, help="colour jitter + random masks (the paper's augmentation) on training samples")
    val_every: int = option(1, range=(1, None), help="epochs between validation passes")
    ckpt_every: int = option(1, range=(1, None), help="epochs between checkpoints")
    max_batches: int = option(0, range=(0, None), help="cap on optimiser steps per epoch (0 = no cap; smoke tests)")
    device: str = option("cpu", help="torch device: cpu or cuda")
    threads: int = option(0, range=(0, None), help="torch intra-op threads (0 = every core of the machine)")
    seed: int = option(0, help="base seed of sampling, augmentation and initialisation")
    cache_dir: str = option("", help="training cache location (default: <out>/../cache/<image_size>px)")
    encoder: str = option(
        "end_to_end", choices=ENCODER_MODES,
        help="end_to_end trains the camera CNNs with the rest; frozen keeps them fixed (from --encoder-from) and "
             "trains from camera features computed once, --feature-copies augmented copies per demo; checkpoints "
             "hold the whole policy either way")
    encoder_from: str = option("", help="checkpoint (directory or pretrained:NAME) whose camera CNNs a frozen run "
                                        "uses (default: the run's own initialisation)")
    init_from: str = option("", help="checkpoint whose whole policy (every weight, cameras included) starts the run, "
                                     "e.g. an end-to-end phase after a frozen one; the model type and sizes must "
                                     "match, the normalisation statistics are the run's own (default: a fresh "
                                     "initialisation)")
    aux_objects: float = option(0.0, range=(0, None),
                                help="weight of the training-only loss regressing every object's position from "
                                     "each frame's embedding (bags with /object_poses; never a policy input); 0 = off")
    object_targets: str = option(
        "named", choices=OBJECT_TARGETS,
        help="what the object-position losses (--stage encoder, --aux-objects) ask for: named = each object's "
             "position in its own output (the features then say which object is where); set = the positions "
             "of the objects a frame holds as an unordered set, matched to the outputs by least cost (the "
             "features say where objects are, not which)")
    gripper_lead: int = option(0, range=(0, 20), metavar="STEPS",
                               help="supervise the gripper command this many steps ahead of the recording, so that "
                                    "the last open-handed approach steps say close too and the closing decision is "
                                    "learned from where the hand is, not from fingers already moving (0 = as "
                                    "recorded; labels only, the policy is unchanged; DAgger rollouts keep the "
                                    "expert's label of each state)")
    feature_copies: int = option(4, range=(0, None), help="augmented feature copies per demo of a frozen-encoder run")

    def __post_init__(self):
        self.model = EARLIER_MODEL_NAMES.get(self.model, self.model)
        self.betas = tuple(self.betas)
        check_fields(self)
        if self.model not in MODEL_NAMES:
            raise FieldError("model", self.model, f"one of {', '.join(MODEL_NAMES)}")
        if self.model in MTL_MODEL_TYPES:
            self.language, self.prompt_demos = True, 0
        elif self.prompt_demos < 1:
            raise FieldError("prompt_demos", self.prompt_demos, "at least 1 (an ICIL model needs a prompt demo)")
        if self.prompt_demos_max and self.prompt_demos_max < self.prompt_demos:
            raise FieldError("prompt_demos_max", self.prompt_demos_max,
                             f"0 (off) or at least prompt_demos ({self.prompt_demos})")
        if not 0 < self.lr_min <= self.lr:
            raise ValueError(f"lr={self.lr}, lr_min={self.lr_min}: need 0 < lr_min <= lr")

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
