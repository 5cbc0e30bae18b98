"""One small wrapper around a LIBERO task: the only place the project touches the simulator.

It fixes the conventions once, here:
- images are upright uint8 (H, W, 3) RGB (LIBERO's raw offscreen renders are flipped vertically);
- the action is the 7-D OSC_POSE delta (dx, dy, dz, droll, dpitch, dyaw) plus gripper, each in
  [-1, 1] (-1 opens the gripper, +1 closes it); anything else is a ValueError;
- after an init state is set, a few no-op steps with the gripper opening let objects that jump on
  state restore land again, as the LIBERO community does before evaluating;
- resets are seeded, so one (task, init state) always gives the same start, which makes a saved
  action sequence replayable in a second env (cameras on) step for step.

``libero`` (and robosuite / mujoco) is imported only when an env is built, so importing
``robossm_ros.sim`` stays cheap and never touches a GL context.
"""
from __future__ import annotations

import atexit
import contextlib
import io
import os
import weakref
from typing import Any

import numpy as np

from robossm_ros.data.episode import ACTION_DIM, IMAGE_SIZE, check_image_size
from robossm_ros.sim import suites as _suites
from robossm_ros.sim.render_detail import (RENDER_DETAIL, RenderStats, apply_render_detail, check_render_detail,
                                           configure_rasterizer)
from robossm_ros.sim.scene_tasks import bddl_path, layout_of, parse_scene_task

# LIBERO's camera names for the project's two cameras ("agentview", "wrist").
_LIBERO_CAMERAS = {"agentview": "agentview", "wrist": "robot0_eye_in_hand"}
_BUILT: "weakref.WeakSet[LiberoEnv]" = weakref.WeakSet()  # envs holding a simulator (and a GL context)


def _close_built() -> None:
    """At exit, free every env's GL context while EGL is still up: robosuite terminates the EGL display in
    an exit handler of its own, and a context freed after that (a worker's cached env, collected at
    interpreter teardown) printed an EGLError traceback from ``__del__``."""
    for env in list(_BUILT):
        env.close()


def _close_before_egl_terminates() -> None:
    # exit handlers run last registered first: re-register after robosuite's (made with the first context)
    atexit.unregister(_close_built)
    atexit.register(_close_built)
SETTLE_ACTION = np.array([0.0] * 6 + [-1.0])  # hold still, gripper open
SAMPLED_SCENE_BASE = 1000  # scene indices from here on are drawn by LIBERO's placement sampler


def _quiet():
    """LIBERO prints an [info] line per benchmark lookup; keep command output readable."""
    return contextlib.redirect_stdout(io.StringIO())


def libero_task(benchmark_name: str, task_name: str):
    """Look up a task of a LIBERO benchmark.

    A scene task (:mod:`robossm_ros.sim.scene_tasks`) resolves to its base task's index (whose init
    states it shares) and a Task whose BDDL is the shipped scene-task file.

    Returns:
        (benchmark object, task index, libero Task namedtuple).

    Raises:
        KeyError: the benchmark or the task name is unknown (lists what exists).
    """
    from libero.libero import benchmark  # deferred: LIBERO (robosuite, mujoco) only when a task is looked up

    known = benchmark.get_benchmark_dict()
    if benchmark_name.lower() not in known:
        raise KeyError(f"unknown LIBERO benchmark {benchmark_name!r}; known: {sorted(known)}")
    with _quiet():
        bench = known[benchmark_name.lower()]()
    names = bench.get_task_names()
    derived = parse_scene_task(task_name)
    if derived is not None and derived.base_task in names:
        # a scene task: the base task's scene and init states, its own shipped BDDL (goal, language)
        path = bddl_path(benchmark_name.lower(), task_name)
        if not path.is_file():
            raise KeyError(f"scene task {task_name!r} has no BDDL file at {path}")
        index = names.index(derived.base_task)
        task = bench.get_task(index)._replace(name=task_name, language=derived.language,
                                               problem_folder=str(path.parent), bddl_file=path.name)
        return bench, index, task
    if task_name not in names:
        raise KeyError(f"task {task_name!r} is not in LIBERO benchmark {benchmark_name!r}; "
                       f"its {len(names)} tasks: {names}")
    index = names.index(task_name)
    return bench, index, bench.get_task(index)


class LiberoEnv:
    """A LIBERO task as a stand-in robot.

    Args:
        suite: a project suite from ``suites.yaml`` (e.g. ``"libero_object"``, ``"kitchen"``) or a
            LIBERO benchmark name (``"libero_90"``); it selects the LIBERO benchmark and max steps.
        task_name: the exact LIBERO task name.
        image_size: square camera resolution in pixels, in ``robossm_ros.data.episode.IMAGE_SIZE_RANGE``.
        cameras: render the two cameras. Without them a step costs about a tenth as much; the
            experts run that way and the successful runs are re-rendered.
        seed: base seed of the reset randomness (fixture placement); the reset for init state i
            uses ``seed + i`` so it is reproducible.
        settle_steps: no-op steps after setting an init state (not counted as episode steps).
        max_steps: episode length limit; default the suite's ``max_steps``.
        render_detail: what the cameras draw, ``full`` or ``fast`` (:mod:`robossm_ros.sim.render_detail`;
            physics is the same under both).

    Raises:
        KeyError: unknown suite or task.
        ValueError: bad image size / settle steps / max steps / render detail.
    """

    def __init__(self, suite: str, task_name: str, image_size: int = IMAGE_SIZE, cameras: bool = True,
                 seed: int = 0, settle_steps: int = 20, max_steps: int | None = None,
                 render_detail: str = RENDER_DETAIL):
        image_size = check_image_size(image_size)
        self.render_detail = check_render_detail(render_detail)
        if settle_steps < 0:
            raise ValueError(f"settle_steps must be >= 0, got {settle_steps}")
        self.suite = suite
        self.task_name = task_name
        self.benchmark_name = _suites.benchmark_name(suite)
        self.image_size = int(image_size)
        self.cameras = bool(cameras)
        self.seed = int(seed)
        self.settle_steps = int(settle_steps)
        self.max_steps = int(max_steps if max_steps is not None else _suites.max_steps(suite))
        if self.max_steps <= 0:
            raise ValueError(f"max_steps must be > 0, got {self.max_steps}")
        bench, index, task = libero_task(self.benchmark_name, task_name)
        self._bench, self._task_index, self._task = bench, index, task
        self._init_states: np.ndarray | None = None
        self._env = None  # LIBERO ControlEnv, built on first use
        self._t = -1  # episode step; -1 until reset()
        self._render = self.cameras  # cameras built and currently rendered
        self._detailed_sim = None  # the MjSim whose renderer has render_detail's meshes
        self.render_stats: RenderStats | None = None  # set when an env with cameras is built
        self.init_state_index = -1

    # ------------------------------------------------------------------ properties
    @property
    def language(self) -> str:
        """The task's natural-language instruction (from its BDDL file)."""
        return self._task.language

    @property
    def init_states(self) -> np.ndarray:
        """(n_init_states, state_dim) LIBERO's fixed initial simulator states of this task; none for a
        scene layout (:mod:`robossm_ros.sim.scene_tasks`), whose scenes are all sampled."""
        if self._init_states is None:
            states = np.asarray(self._bench.get_task_init_states(self._task_index))
            self._init_states = states[:0] if layout_of(self.task_name) else states
        return self._init_states

    @property
    def n_init_states(self) -> int:
        return int(self.init_states.shape[0])

    @property
    def t(self) -> int:
        """Steps taken since the last reset."""
        return self._t

    @property
    def rendering(self) -> bool:
        """Whether observations currently carry camera images."""
        return self._render

    def set_rendering(self, on: bool) -> None:
        """Switch camera rendering of an env built with ``cameras=True`` off or on.

        Rendering costs ~10x the physics; an expert can run with it off and its successful run be
        replayed with it on, in the same env (physics does not depend on rendering).

        Raises:
            ValueError: turning it on in an env built without cameras.
        """
        if on and not self.cameras:
            raise ValueError(f"{self.task_name}: env was built with cameras=False; cannot render")
        if self._env is not None:
            for cam in _LIBERO_CAMERAS.values():
                self._env.env.modify_observable(f"{cam}_image", "enabled", bool(on))
                self._env.env.modify_observable(f"{cam}_image", "active", bool(on))
        self._render = bool(on)

    @property
    def raw(self):
        """The underlying robosuite/LIBERO environment (privileged: experts and tests only)."""
        return self._build().env

    @property
    def sim(self):
        """The MuJoCo sim (privileged: experts and tests only)."""
        return self._build().env.sim

    # ------------------------------------------------------------------ build
    def _build(self):
        if self._env is not None:
            return self._env
        os.environ.setdefault("MUJOCO_GL", "egl")
        if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
        configure_rasterizer()
        from libero.libero import get_libero_path  # deferred: LIBERO only when an env is built, after MUJOCO_GL
        from libero.libero.envs.env_wrapper import ControlEnv  # deferred: imports robosuite and mujoco

        bddl = os.path.join(get_libero_path("bddl_files"), self._task.problem_folder,
                            self._task.bddl_file)
        kwargs: dict[str, Any] = dict(
            bddl_file_name=bddl, has_renderer=False, has_offscreen_renderer=self.cameras,
            use_camera_obs=self.cameras, camera_names=list(_LIBERO_CAMERAS.values()),
            camera_heights=self.image_size, camera_widths=self.image_size,
            # soft resets (0.1-0.3 s instead of 2-6 s); the init state sets every joint anyway
            hard_reset=False,
            # the wrapper, not robosuite, decides when an episode ends
            horizon=10**9, ignore_done=True,
        )
        with _quiet():
            self._env = ControlEnv(**kwargs)
        _BUILT.add(self)
        _close_before_egl_terminates()
        self._apply_render_detail()
        if self.cameras and not self._render:
            self.set_rendering(False)
        return self._env

    def _make_current(self) -> None:
        """Make this env's GL context the current one before it renders. robosuite renders into
        whichever context is current, and with several envs in one process (the evaluation's worker,
        the benchmark) that is the last one built: another scene's meshes, or another render detail."""
        if self._render:
            self._env.env.sim._render_context_offscreen.gl_ctx.make_current()

    def _apply_render_detail(self) -> None:
        """Give the renderer of the current compiled model its meshes (once per model: a hard reset
        would compile a new one)."""
        sim = self._env.env.sim
        if self.cameras and sim is not self._detailed_sim:
            self.render_stats = apply_render_detail(sim, self.render_detail, list(_LIBERO_CAMERAS.values()))
            self._detailed_sim = sim

    # ------------------------------------------------------------------ episode
    def reset(self, init_state_index: int) -> dict:
        """Start an episode from scene ``init_state_index`` (then settle).

        ``0 <= i < n_init_states`` is one of LIBERO's fixed init states; ``i >= SAMPLED_SCENE_BASE``
        (1000) is a fresh scene drawn by the task's own LIBERO placement sampler from the seed
        ``seed + i`` — the same i always gives the same scene, and sampled scenes never coincide
        with the fixed init states the benchmark evaluates on (so they can serve as prompt
        demonstrations of a test task without using up its evaluation scenes).

        Returns:
            the canonical observation (see :meth:`observation`).

        Raises:
            IndexError: the index is neither a fixed init state nor a sampled scene.
        """
        n = self.n_init_states
        if n == 0 and isinstance(init_state_index, (int, np.integer)) and 0 <= init_state_index < SAMPLED_SCENE_BASE:
            raise IndexError(f"{self.task_name}: a scene layout has no LIBERO init states; its scenes are "
                             f"sampled: init_state_index >= {SAMPLED_SCENE_BASE}, got {init_state_index}")
        if not isinstance(init_state_index, (int, np.integer)) or not (
                0 <= init_state_index < n or init_state_index >= SAMPLED_SCENE_BASE):
            raise IndexError(f"{self.task_name}: init_state_index must be an int in [0, {n}) (LIBERO "
                             f"init states) or >= {SAMPLED_SCENE_BASE} (sampled scenes), "
                             f"got {init_state_index!r}")
        env = self._build()
        # robosuite/LIBERO placement samplers draw from the global numpy RNG: seed it for a
        # reproducible reset and put the caller's RNG state back afterwards.
        saved = np.random.get_state()
        try:
            np.random.seed((self.seed + int(init_state_index)) % 2**32)
            env.reset()
        finally:
            np.random.set_state(saved)
        self._apply_render_detail()
        # robosuite's gripper integrates its command in ``current_action``, which a soft reset
        # keeps: left alone, the settle steps would start from wherever the last episode left the
        # gripper (~1e-4 m of finger travel). Zero it as a fresh env has it, so every start
        # depends on the scene index only, never on the episodes before it.
        for robot in env.env.robots:
            gripper = getattr(robot, "gripper", None)
            if gripper is not None and hasattr(gripper, "current_action"):
                gripper.current_action = np.zeros_like(gripper.current_action)
        if init_state_index < n:
            env.set_init_state(self.init_states[init_state_index])
        else:
            # a soft reset keeps the previous episode's velocities and clock: restore the sampled
            # poses alone, at rest, so the scene does not depend on what ran before it
            sim = env.env.sim
            nq = sim.model.nq
            state = np.asarray(env.get_sim_state(), dtype=np.float64).copy()
            state[0] = 0.0
            state[1 + nq:] = 0.0
            env.set_init_state(state)
        render = self._render
        if render:  # nobody sees the settle steps: don't render them
            self.set_rendering(False)
        try:
            for _ in range(self.settle_steps):
                env.step(SETTLE_ACTION)
        finally:
            if render:
                self.set_rendering(True)
        self._t = 0
        self.init_state_index = int(init_state_index)
        return self.observation()

    def step(self, action) -> tuple[dict, bool, bool]:
        """Apply one 7-D action for one control step (20 Hz).

        Returns:
            (obs, done, success): ``success`` is LIBERO's own check of the task goal; ``done`` is
            success or the step limit reached.

        Raises:
            ValueError: the action is not 7 finite numbers in [-1, 1].
            RuntimeError: ``reset`` was not called first.
        """
        a = validate_action(action)
        if self._t < 0:
            raise RuntimeError(f"{self.task_name}: call reset(init_state_index) before step()")
        self._make_current()
        raw_obs = self._env.step(a)[0]
        self._t += 1
        success = self.check_success()
        return self.observation(raw_obs), success or self._t >= self.max_steps, success

    def check_success(self) -> bool:
        """LIBERO's goal check (all goal predicates of the task's BDDL hold)."""
        return bool(self._build().check_success())

    def goal_predicates(self) -> list[tuple[str, ...]]:
        """The task's goal as BDDL predicates, e.g. ``[("in", "ketchup_1", "basket_1_region")]``."""
        return [tuple(p) for p in self.raw.parsed_problem["goal_state"]]

    def goal_progress(self) -> list[bool]:
        """Which goal predicates hold now, one bool per :meth:`goal_predicates` entry.

        The basis of LIBERO-Long partial credit (each placed object counts).
        """
        raw = self.raw
        return [bool(raw._eval_predicate(list(p))) for p in self.goal_predicates()]

    def get_sim_state(self) -> np.ndarray:
        """The flattened MuJoCo state (time, qpos, qvel), float64."""
        return np.array(self._build().get_sim_state(), dtype=np.float64)

    def set_sim_state(self, state: np.ndarray) -> dict:
        """Restore a state from :meth:`get_sim_state` and return its observation (re-rendered).

        Raises:
            ValueError: the state has the wrong size for this task's model.
        """
        env = self._build()
        state = np.asarray(state, dtype=np.float64)
        expected = env.get_sim_state().shape
        if state.shape != expected:
            raise ValueError(f"{self.task_name}: sim state must have shape {expected}, "
                             f"got {state.shape}")
        env.regenerate_obs_from_state(state)
        if self._t < 0:
            self._t = 0
        return self.observation()

    def observation(self, raw_obs: dict | None = None) -> dict:
        """The canonical observation of the current simulator state.

        Args:
            raw_obs: robosuite's observation dict of this state if already computed (saves a
                second render).

        Returns:
            dict with ``"joint_pos"`` (7,) f64, ``"gripper"`` (2,) f64 finger joint positions,
            ``"agentview"`` and ``"wrist"`` (H, W, 3) uint8 upright (only while rendering), and
            ``"privileged"`` (see :meth:`privileged`; for the experts, never for a policy).
        """
        raw = self._build().env
        obs = None
        if self._render:
            if raw_obs is None:
                self._make_current()
                raw_obs = raw._get_observations(force_update=True)
            obs = raw_obs
        sim, robot = raw.sim, raw.robots[0]
        out = {
            "joint_pos": np.array(sim.data.qpos[robot._ref_joint_pos_indexes], dtype=np.float64),
            "gripper": np.array(sim.data.qpos[robot._ref_gripper_joint_pos_indexes],
                                dtype=np.float64),
        }
        if self._render:
            for ours, theirs in _LIBERO_CAMERAS.items():
                # LIBERO's offscreen frames are upside down (rows flipped, not mirrored)
                out[ours] = np.ascontiguousarray(obs[f"{theirs}_image"][::-1])
        out["privileged"] = self.privileged()
        return out

    def privileged(self) -> dict:
        """Simulator ground truth for the scripted experts.

        Returns:
            ``{"eef_pos": (3,), "eef_mat": (3, 3) end-effector rotation (world), "objects":
            {name: {"pos": (3,), "mat": (3, 3)}}, "sites": {name: {"pos", "mat"}}, "joints":
            {object name: (n,) joint positions of articulated objects}}`` for every object, fixture
            and region site of the task.
        """
        raw = self._build().env
        data = raw.sim.data
        robot = raw.robots[0]
        eef_site = robot.eef_site_id
        objects = {}
        for name in list(raw.objects_dict) + list(raw.fixtures_dict):
            bid = raw.obj_body_id[name]
            objects[name] = {"pos": data.body_xpos[bid].copy(),
                             "mat": data.body_xmat[bid].reshape(3, 3).copy()}
        sites = {}
        for name in raw.object_sites_dict:
            sid = raw.sim.model.site_name2id(name)
            sites[name] = {"pos": data.site_xpos[sid].copy(),
                           "mat": data.site_xmat[sid].reshape(3, 3).copy()}
        joints = {}
        for name in list(raw.objects_dict) + list(raw.fixtures_dict):
            obj = raw.get_object(name)
            js = [j for j in getattr(obj, "joints", []) if j in raw.sim.model.joint_names]
            hinge = [j for j in js if raw.sim.model.jnt_type[raw.sim.model.joint_name2id(j)] != 0]
            if hinge:
                joints[name] = np.array([data.qpos[raw.sim.model.get_joint_qpos_addr(j)]
                                         for j in hinge], dtype=np.float64)
        return {
            "eef_pos": data.site_xpos[eef_site].copy(),
            "eef_mat": data.site_xmat[eef_site].reshape(3, 3).copy(),
            "objects": objects, "sites": sites, "joints": joints,
        }

    def close(self) -> None:
        """Free the simulator (and its GL context). The env can be rebuilt by using it again."""
        if self._env is not None:
            with contextlib.suppress(Exception):
                self._env.close()
            self._env = None
        self._detailed_sim = None
        self._t = -1
        self._render = self.cameras

    def __enter__(self) -> "LiberoEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"LiberoEnv(suite={self.suite!r}, task_name={self.task_name!r}, "
                f"image_size={self.image_size}, cameras={self.cameras}, render_detail={self.render_detail!r})")


def validate_action(action) -> np.ndarray:
    """Check an action and return it as a float64 (7,) array.

    Raises:
        ValueError: wrong shape, non-numeric, NaN/inf, or a component outside [-1, 1].
    """
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action must be {ACTION_DIM} numbers (OSC_POSE delta + gripper), "
                         f"got {action!r}") from exc
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},) (dx, dy, dz, droll, dpitch, "
                         f"dyaw, gripper), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    if np.any(np.abs(a) > 1.0 + 1e-9):
        bad = [i for i in range(ACTION_DIM) if abs(a[i]) > 1.0 + 1e-9]
        raise ValueError(f"action components must lie in [-1, 1]; components {bad} are "
                         f"{a[bad].tolist()}")
    return np.clip(a, -1.0, 1.0)
