"""The in-memory demonstration/episode: what bags, the simulator, training and the policy exchange.

Conventions (the same everywhere: bags, training, evaluation, nodes):
- images are uint8 (T, H, W, 3) RGB, upright (LIBERO's raw renders are flipped; the sim wrapper
  fixes that once);
- ``joint_pos`` (T, 7) and ``gripper`` (T, 2) are float64, as in sensor_msgs/JointState;
- ``actions`` (T, 7) float64: OSC_POSE delta (dx, dy, dz, droll, dpitch, dyaw) + gripper, in [-1, 1];
  ``actions[t]`` is the action taken after observing step t;
- ``stamps_ns`` (T,) int64 nanoseconds, one per control step (generated demos: one control period of the
  wire contract, ``robossm_ros.data.contract.load_contract().period_ns``, apart);
- ``object_poses`` (optional, training-only ground truth from the simulator, never a policy input):
  :class:`ObjectPoses` with ``poses`` (T, n_objects, 7) float64 = world-frame position xyz (m)
  then quaternion (x, y, z, w), one row per name in ``names``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ACTION_DIM = 7
JOINT_DIM = 7
GRIPPER_DIM = 2
PROPRIO_DIM = JOINT_DIM + GRIPPER_DIM
ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
CAMERAS = ("agentview", "wrist")
MAX_ABS_VALUE = 1e6
"""Largest joint position, gripper width or action magnitude an episode may hold. No joint angle, width or
command in any unit comes near it; a larger (finite) value is corruption, and would overflow float32 once
normalised (1e38 / std 0.01), poisoning a policy's recurrent state."""
IMAGE_SIZE = 64
"""Camera image side in pixels (images are square) of new demonstrations, training runs and encoders, and of
a simulator that serves no checkpoint. Whatever serves or evaluates a checkpoint takes the checkpoint's own
(``encoder.image_size``, :func:`robossm_ros.models.checkpoint.checkpoint_image_size`)."""
IMAGE_SIZE_RANGE = (32, 1024)
"""Image sides a policy takes and the simulator renders, inclusive: the encoder's four stride-2
convolutions need 32 px; 1024 px bounds what one render costs. Bags may hold any size (a policy refuses
bags of another size than its own)."""


def check_image_size(size, what: str = "image_size") -> int:
    """``size`` as a camera image side in :data:`IMAGE_SIZE_RANGE`.

    Raises:
        ValueError: not an int in the range (naming ``what`` and the range).
    """
    lo, hi = IMAGE_SIZE_RANGE
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not lo <= size <= hi:
        raise ValueError(f"{what} must be an int in [{lo}, {hi}] (pixels per side), got {size!r}")
    return int(size)


@dataclass
class EpisodeInfo:
    """What a demonstration is of. Bags recorded elsewhere may lack it; the caller then supplies it."""

    suite: str = ""
    task: str = ""
    language: str = ""
    init_state_index: int = -1
    success: bool = True
    render_detail: str = ""  # the simulator renderer that made the images (full, fast); "" = not recorded
    generation: dict = field(default_factory=dict)  # how a generated demo was made (expert seed, action noise, ...)

    @property
    def demonstration(self) -> bool:
        """Whether this episode may be shown as a prompt: the task done, not a policy's rollout labelled
        after the fact (a DAgger bag, ``generation["dagger"]``: a training query only)."""
        return bool(self.success) and "dagger" not in self.generation


@dataclass
class ObjectPoses:
    """Every object's pose per step: simulator ground truth for auxiliary training signals only."""

    names: tuple[str, ...]  # (n_objects,) object / fixture names, the order of poses' axis 1
    poses: np.ndarray  # (T, n_objects, 7) float64: x, y, z (m, world) then qx, qy, qz, qw

    def __post_init__(self) -> None:
        self.names = tuple(self.names)


@dataclass
class Episode:
    agentview: np.ndarray  # (T, H, W, 3) uint8
    wrist: np.ndarray  # (T, H, W, 3) uint8
    joint_pos: np.ndarray  # (T, 7) float64
    gripper: np.ndarray  # (T, 2) float64
    actions: np.ndarray  # (T, 7) float64
    stamps_ns: np.ndarray  # (T,) int64
    info: EpisodeInfo = field(default_factory=EpisodeInfo)
    object_poses: ObjectPoses | None = None  # training-only; None when the bag/recording lacks it

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def proprio(self) -> np.ndarray:
        """(T, 9) joint positions then gripper, the policy's proprio input."""
        return np.concatenate([self.joint_pos, self.gripper], axis=1)

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.agentview.shape[1]), int(self.agentview.shape[2])

    def validate(self, source: str = "episode") -> "Episode":
        """Check shapes, dtypes, equal stream lengths, and that joints, gripper and actions are finite
        and at most MAX_ABS_VALUE in magnitude (a NaN / inf / 1e300 value names the field and step).

        Raises:
            ValueError: naming ``source`` and the offending field with expected vs. found.
        """
        T = len(self)
        expect = {
            "agentview": (np.uint8, 4), "wrist": (np.uint8, 4), "joint_pos": (np.float64, 2),
            "gripper": (np.float64, 2), "actions": (np.float64, 2), "stamps_ns": (np.int64, 1),
        }
        for name, (dtype, ndim) in expect.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.dtype != dtype or a.ndim != ndim:
                got = f"{getattr(a, 'dtype', type(a).__name__)} ndim={getattr(a, 'ndim', '?')}"
                raise ValueError(f"{source}: field {name!r} must be {np.dtype(dtype)} with ndim={ndim}, got {got}")
            if a.shape[0] != T:
                raise ValueError(f"{source}: unequal stream lengths: {name!r} has {a.shape[0]} steps, "
                                 f"actions has {T}")
        for name, width in (("joint_pos", JOINT_DIM), ("gripper", GRIPPER_DIM), ("actions", ACTION_DIM)):
            if getattr(self, name).shape[1] != width:
                raise ValueError(f"{source}: field {name!r} must have {width} columns, "
                                 f"got {getattr(self, name).shape[1]}")
        for cam in CAMERAS:
            img = getattr(self, cam)
            if img.shape[-1] != 3:
                raise ValueError(f"{source}: {cam} images must be RGB (H, W, 3), got shape {img.shape[1:]}")
        if self.agentview.shape[1:] != self.wrist.shape[1:]:
            raise ValueError(f"{source}: agentview {self.agentview.shape[1:]} and wrist "
                             f"{self.wrist.shape[1:]} image sizes differ")
        if T == 0:
            raise ValueError(f"{source}: episode has no steps")
        self._validate_values(source)
        if self.object_poses is not None:
            self._validate_object_poses(source, T)
        return self

    def _validate_values(self, source: str) -> None:
        """Every joint, gripper and action value finite and at most MAX_ABS_VALUE in magnitude."""
        labels = {"joint_pos": [f"joint {i}" for i in range(JOINT_DIM)],
                  "gripper": [f"finger {i}" for i in range(GRIPPER_DIM)], "actions": list(ACTION_NAMES)}
        for name, cols in labels.items():
            a = getattr(self, name)
            with np.errstate(invalid="ignore"):
                bad = ~np.isfinite(a) | (np.abs(a) > MAX_ABS_VALUE)
            if bad.any():
                t, c = (int(v) for v in np.argwhere(bad)[0])
                v = float(a[t, c])
                want = "finite" if not np.isfinite(v) else f"at most {MAX_ABS_VALUE:g} in magnitude"
                raise ValueError(f"{source}: field {name!r} must be {want}, got {v!r} at step {t} ({cols[c]}); "
                                 f"{int(bad.sum())} such value(s)")

    def _validate_object_poses(self, source: str, T: int) -> None:
        op = self.object_poses
        if not isinstance(op, ObjectPoses):
            raise ValueError(f"{source}: field 'object_poses' must be an ObjectPoses or None, "
                             f"got {type(op).__name__}")
        names = op.names
        if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            raise ValueError(f"{source}: field 'object_poses.names' must be distinct non-empty "
                             f"strings, got {list(names)}")
        a = op.poses
        if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.ndim != 3:
            got = f"{getattr(a, 'dtype', type(a).__name__)} ndim={getattr(a, 'ndim', '?')}"
            raise ValueError(f"{source}: field 'object_poses.poses' must be float64 with ndim=3, got {got}")
        if a.shape[1:] != (len(names), 7):
            raise ValueError(f"{source}: field 'object_poses.poses' must have shape (T, {len(names)}, 7) "
                             f"(one xyz + xyzw quaternion per name), got {a.shape}")
        if a.shape[0] != T:
            raise ValueError(f"{source}: unequal stream lengths: 'object_poses' has {a.shape[0]} steps, "
                             f"actions has {T}")
        if not np.isfinite(a).all():
            t, i, _ = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"{source}: field 'object_poses.poses' must be finite, got "
                             f"{a[t, i].tolist()} for {names[i]!r} at step {t}")
