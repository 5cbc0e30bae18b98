"""Scripted experts: the contract, the OSC servo and a phase runner shared by every skill.

An expert reads privileged simulator state (object and site poses, the end-effector pose) and
emits one 7-D OSC_POSE action per control step. It holds the hand top-down and turns it only
about the vertical (a "yaw"), except where a skill says otherwise.

Randomness (approach offsets, speeds, pauses) comes from the ``rng`` it is given, so a seeded
expert is reproducible and different seeds give different, still successful, demonstrations.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from robossm_ros.sim.action_noise import ActionNoise

# robosuite OSC_POSE maps an action of 1 to this much motion per control step (its output_max).
OSC_POS_SCALE = 0.05  # m
OSC_ROT_SCALE = 0.5  # rad

# The hand pointing straight down with the fingers closing along world y (LIBERO's start pose).
# Columns are the end-effector axes in the world: x -> +y, y -> +x, z -> -z.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GRIPPER_OPEN, GRIPPER_CLOSE = -1.0, 1.0


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit ``axis`` (Rodrigues)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-8:
        return np.zeros(3)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if np.pi - angle < 1e-4:  # near 180 deg the skew part vanishes: use the diagonal
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        axis *= np.where(v >= 0, 1.0, -1.0)
        return axis / np.linalg.norm(axis) * angle
    return v / (2.0 * np.sin(angle)) * angle


def hand_rotation(yaw: float, tilt: float = 0.0, tilt_axis: np.ndarray | None = None) -> np.ndarray:
    """Target hand orientation: top-down turned by ``yaw`` about world z, optionally tilted."""
    r = rot_z(yaw) @ R_DOWN
    if tilt:
        r = rot_axis(tilt_axis if tilt_axis is not None else np.array([1.0, 0, 0]), tilt) @ r
    return r


def closing_axis(yaw: float) -> np.ndarray:
    """World direction along which the fingers close at hand yaw ``yaw`` (the hand's x axis)."""
    return (rot_z(yaw) @ R_DOWN)[:, 0]


def yaw_for_closing(angle: float) -> float:
    """Hand yaw that closes the fingers along the horizontal direction ``angle`` (rad).

    The gripper is symmetric under a half turn, so the result is folded into [-pi/2, pi/2),
    the range reachable from the start pose without winding the wrist.
    """
    yaw = angle - np.pi / 2
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


def hand_frame(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """Hand orientation with the fingers pointing along ``approach`` and closing along ``closing``.

    Columns (end-effector axes in the world): x = closing axis, y = z cross x, z = approach.
    """
    z = np.asarray(approach, float) / np.linalg.norm(approach)
    x = np.asarray(closing, float) - np.dot(closing, z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def nearest_frame(approach: np.ndarray, closing: np.ndarray, current: np.ndarray) -> np.ndarray:
    """:func:`hand_frame` with the closing axis sign (the gripper is symmetric) that needs the
    smaller turn from ``current`` (the experts pass the start pose R_DOWN: measured from the
    unwound wrist, the other sign can drive the last joint into its limit)."""
    frames = [hand_frame(approach, closing), hand_frame(approach, -np.asarray(closing, float))]
    return min(frames, key=lambda r: np.linalg.norm(rotvec(r @ current.T)))


def top_down_along(direction: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Top-down hand whose closing axis (and 21 cm palm) lies along horizontal ``direction``."""
    return nearest_frame([0.0, 0.0, -1.0], direction, current)


def servo(priv: dict, pos: np.ndarray, rot: np.ndarray, gripper: float,
          speed: float = 1.0, rot_speed: float = 1.0) -> np.ndarray:
    """Proportional OSC_POSE action towards an end-effector pose.

    Args:
        priv: the env's privileged state (``eef_pos``, ``eef_mat``).
        pos: (3,) target position of the grip site (world).
        rot: (3, 3) target hand orientation (world).
        gripper: -1 open .. +1 close.
        speed: cap on the position action norm (1 = 5 cm per step).
        rot_speed: cap on the rotation action norm (1 = 0.5 rad per step).

    Returns:
        (7,) float64 action in [-1, 1].
    """
    dp = (np.asarray(pos, float) - priv["eef_pos"]) / OSC_POS_SCALE
    n = np.linalg.norm(dp)
    if n > speed:
        dp *= speed / n
    dr = rotvec(rot @ priv["eef_mat"].T) / OSC_ROT_SCALE
    n = np.linalg.norm(dr)
    if n > rot_speed:
        dr *= rot_speed / n
    a = np.concatenate([dp, dr, [gripper]])
    return np.clip(a, -1.0, 1.0)


def offset_from_start(offset, rot: np.ndarray | None = None):
    """A phase target fixed at (end-effector position when the phase starts) + ``offset``.

    Args:
        offset: (3,) world offset.
        rot: target orientation; default the orientation at the start.
    """
    state: dict = {}

    def target(priv: dict):
        if not state:
            state["pos"] = priv["eef_pos"] + np.asarray(offset, float)
            state["rot"] = priv["eef_mat"].copy() if rot is None else rot
        return state["pos"], state["rot"]

    return target


def rise_to(z: float, rot: np.ndarray | None = None):
    """A phase target straight above the position where the phase starts, at height ``z``."""
    state: dict = {}

    def target(priv: dict):
        if not state:
            state["pos"] = np.array([priv["eef_pos"][0], priv["eef_pos"][1], z])
            state["rot"] = priv["eef_mat"].copy() if rot is None else rot
        return state["pos"], state["rot"]

    return target


@dataclass
class Phase:
    """One waypoint of a script: servo to a pose (recomputed each step) with a gripper command.

    The phase ends when the pose is reached within ``tol`` (and ``min_steps`` passed), when
    ``until`` says so, or after ``max_steps`` (then the script goes on; later checks catch a
    failed grasp).
    """

    name: str
    target: Callable[[dict], tuple[np.ndarray, np.ndarray]] | None
    """priv -> (position, rotation); None holds the pose the phase started at."""
    gripper: float = GRIPPER_OPEN
    tol: float = 0.01
    """Position tolerance (m)."""
    rot_tol: float = 0.08
    """Orientation tolerance (rad)."""
    min_steps: int = 0
    max_steps: int = 120
    speed: float = 1.0
    rot_speed: float = 1.0
    until: Callable[[dict], bool] | None = None
    steps: int = field(default=0, init=False)
    _hold: tuple | None = field(default=None, init=False, repr=False)

    def action(self, priv: dict) -> tuple[np.ndarray, bool]:
        """(action, finished) for this step."""
        if self.target is None:
            if self._hold is None:
                self._hold = (priv["eef_pos"].copy(), priv["eef_mat"].copy())
            pos, rot = self._hold
        else:
            pos, rot = self.target(priv)
        self.steps += 1
        a = servo(priv, pos, rot, self.gripper, self.speed, self.rot_speed)
        reached = (np.linalg.norm(pos - priv["eef_pos"]) < self.tol
                   and np.linalg.norm(rotvec(rot @ priv["eef_mat"].T)) < self.rot_tol)
        done = self.steps >= self.max_steps or (
            self.steps >= self.min_steps
            and (self.until(priv) if self.until is not None else reached))
        return a, done


class Expert(abc.ABC):
    """A scripted demonstrator for one task: ``act(obs)`` once per control step.

    Args:
        env: the task's :class:`~robossm_ros.sim.libero_env.LiberoEnv` (privileged access).
        rng: randomness of this demonstration (offsets, speeds, pauses).
    """

    hold_jitter: int = 0
    """Extra steps, drawn at random up to this many, added to each of the script's pauses (before the
    descent, after the carry): a grasp then closes at more varied steps (``robossm demos generate
    --hold-jitter``)."""

    def __init__(self, env, rng: np.random.Generator):
        self.env = env
        self.rng = rng
        self.gave_up = False

    @abc.abstractmethod
    def act(self, obs: dict) -> np.ndarray:
        """The next (7,) action for observation ``obs`` (uses ``obs["privileged"]``)."""

    @property
    def done(self) -> bool:
        """True once the script has nothing left to do (then the attempt failed)."""
        return self.gave_up


class PhaseExpert(Expert):
    """An expert that runs a queue of :class:`Phase` objects, refilled by :meth:`plan`.

    Subclasses implement ``plan(priv) -> list[Phase]`` (called when the queue runs dry; return
    an empty list to give up) and may check state between phases in ``on_phase_end``.
    """

    def __init__(self, env, rng: np.random.Generator):
        super().__init__(env, rng)
        self.queue: list[Phase] = []
        self.current: Phase | None = None
        self.t = 0

    @abc.abstractmethod
    def plan(self, priv: dict) -> list[Phase]:
        """Phases to run next (empty: nothing left, give up)."""

    def on_phase_end(self, phase: Phase, priv: dict) -> None:
        """Hook after each phase (e.g. drop the rest of the queue to retry a failed grasp)."""

    def pause(self, lo: int = 0, hi: int = 4, gripper: float = GRIPPER_OPEN) -> list[Phase]:
        """A random short hold (lo..hi steps, plus up to ``hold_jitter`` more), so demonstrations
        differ in timing."""
        n = int(self.rng.integers(lo, hi + self.hold_jitter + 1))
        return [Phase("pause", None, gripper, min_steps=n, max_steps=n)] if n else []

    def act(self, obs: dict) -> np.ndarray:
        priv = obs["privileged"]
        self.t += 1
        for _ in range(64):  # skip phases that finish immediately
            if self.current is None:
                if not self.queue:
                    self.queue = list(self.plan(priv))
                    if not self.queue:
                        self.gave_up = True
                        return np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], float)
                self.current = self.queue.pop(0)
            a, finished = self.current.action(priv)
            if not finished:
                return a
            phase, self.current = self.current, None
            self.on_phase_end(phase, priv)
            if phase.steps > 0:
                return a
        return a


@dataclass
class Rollout:
    """What one expert attempt did."""

    actions: np.ndarray  # (T, 7) float64: the expert's clean actions (the labels)
    success: bool
    steps: int
    goal_progress: list[bool]
    executed: np.ndarray | None = None  # (T, 7): what the simulator got, if noise made it differ
    noise_sigma: float = 0.0  # this attempt's action-noise standard deviation

    @property
    def applied(self) -> np.ndarray:
        """The actions the simulator executed (replaying them from the same scene repeats the attempt)."""
        return self.actions if self.executed is None else self.executed


def run_expert(env, expert_cls, init_state_index: int, rng: np.random.Generator,
               max_steps: int | None = None,
               on_step: Callable[[dict, np.ndarray], None] | None = None,
               noise: ActionNoise | None = None, noise_rng: np.random.Generator | None = None,
               hold_jitter: int = 0) -> Rollout:
    """Run one expert attempt from an init state until success, give-up or the step limit.

    Args:
        env: a LiberoEnv (cameras off is fastest).
        expert_cls: callable ``(env, rng) -> Expert``.
        init_state_index: LIBERO init state.
        rng: the attempt's randomness.
        max_steps: limit (default: the env's).
        on_step: called with (obs before the action, the expert's action) each step (recording).
        noise: perturb the executed actions (:class:`ActionNoise`); the labels stay clean.
        noise_rng: the noise's own randomness (so the expert's draws do not depend on it).
        hold_jitter: see :attr:`Expert.hold_jitter`.

    Returns:
        a :class:`Rollout`; ``success`` is the simulator's own check.
    """
    limit = max_steps or env.max_steps
    obs = env.reset(init_state_index)
    if hold_jitter < 0:
        raise ValueError(f"hold_jitter must be >= 0 steps, got {hold_jitter}")
    expert = expert_cls(env, rng)
    expert.hold_jitter = int(hold_jitter)  # a GoalSequence passes it on to the sub-experts it makes
    noise = noise or ActionNoise()
    noise_rng = noise_rng if noise_rng is not None else np.random.default_rng(0)
    sigma = noise.demo_sigma(noise_rng)
    actions, executed = [], []
    success = False
    for _ in range(limit):
        a = expert.act(obs)
        if expert.done:
            break
        if on_step is not None:
            on_step(obs, a)
        actions.append(a)
        applied = noise.perturb(a, sigma, noise_rng)
        executed.append(applied)
        obs, done, success = env.step(applied)
        if success or done:
            break
    acts = np.array(actions, dtype=np.float64).reshape(-1, 7)
    done_acts = np.array(executed, dtype=np.float64).reshape(-1, 7)
    return Rollout(acts, bool(success), len(actions), env.goal_progress(),
                   executed=None if sigma == 0.0 else done_acts, noise_sigma=sigma)
