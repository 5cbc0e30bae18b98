"""Demonstration generation: scripted experts in LIBERO -> one rosbag2 bag per successful demo.

Pipeline per (task, init state), one simulator per worker process:

1. run the expert with rendering off (~10x faster than with cameras); keep it only if LIBERO's
   own ``check_success`` says the task was done — failed attempts are discarded, never saved;
2. replay the same actions from the same (seeded) init state with both cameras on, recording the
   observation before every action, and check the replay succeeds at the same step (MuJoCo is
   deterministic, so it does; a mismatch is discarded and reported);
3. write the Episode with ``robossm_ros.data.bag_write.write_episode`` (atomic: the bag appears
   under its final name only when complete).

Layout: ``OUT/<suite>/<task>/demo_<init:03d>`` (a bag directory). Demo i of a task comes from
init state i (or, with ``scenes="sampled"``, from sampled scene 1000 + i); an init state where the expert fails is skipped and the next one is used, so a
run is deterministic for a given seed and a rerun skips the bags that already exist (resume)
and the init states already known to fail with that seed (``.expert_failures.json``).
"""
from __future__ import annotations

import json
import os
import shutil
import time
import zlib
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.contract import load_contract
from robossm_ros.config import check_fields, option
from robossm_ros.data.episode import IMAGE_SIZE, IMAGE_SIZE_RANGE, Episode, EpisodeInfo, ObjectPoses
from robossm_ros.sim import suites as _suites
from robossm_ros.resources import data_root
from robossm_ros.sim.action_noise import ARM_DIMS, NOISE_SCHEDULES, ActionNoise
from robossm_ros.sim.libero_env import SAMPLED_SCENE_BASE, LiberoEnv  # cheap: libero loads on first env
from robossm_ros.sim.render_detail import RENDER_DETAIL, RENDER_REVISION, render_detail_option
from robossm_ros.workers import die_with_parent

LIBERO_INIT_STATES = 50
"""Fixed init states LIBERO ships per task (0..49): the scenes evaluation starts from."""
SCENES = ("libero", "sampled")
"""Where a task's demos start: LIBERO's fixed init states, or scenes from the task's placement sampler."""


def demo_path(out: str | Path, suite: str, task: str, init_state_index: int) -> Path:
    """Where the bag of the demo from ``init_state_index`` lives."""
    return Path(out) / suite / task / f"demo_{init_state_index:03d}"


def attempt_rng(seed: int, task: str, init_state_index: int, stream: str = "") -> np.random.Generator:
    """The expert's randomness for one attempt: depends on (seed, task, init) only, not on the
    order or the worker that runs it. ``stream`` names an independent sequence of the same attempt
    (the action noise), so that adding one leaves the expert's own draws as they were."""
    key = [int(seed), zlib.crc32(task.encode()), int(init_state_index)]
    return np.random.default_rng(key + ([zlib.crc32(stream.encode())] if stream else []))


def existing_demos(out: str | Path, suite: str, task: str) -> set[int]:
    """Init-state indices whose bag already exists (complete: bags appear atomically)."""
    d = Path(out) / suite / task
    found = set()
    if d.is_dir():
        for p in d.iterdir():
            if p.name.startswith("demo_") and (p / "metadata.yaml").is_file():
                try:
                    found.add(int(p.name[len("demo_"):]))
                except ValueError:
                    continue
    return found


FAILURES_FILE = ".expert_failures.json"  # hidden: bag readers skip it
STALE_TMP_S = 60.0
"""A hidden temporary of ``write_episode`` (``.demo_007.tmp-*``) or of ``save_failures`` untouched for this
long belongs to a run that was killed (a bag is written in seconds)."""


def clean_stale_temporaries(out: str | Path, suite: str, tasks: list[str],
                            older_than_s: float = STALE_TMP_S) -> list[Path]:
    """Remove what killed runs left in the tasks' directories: ``.demo_*.tmp-*`` directories and
    ``.expert_failures.json.tmp-*`` files last modified more than ``older_than_s`` ago (a concurrent
    run's fresh temporaries are left alone). Returns the removed paths."""
    removed = []
    now = time.time()
    for task in tasks:
        d = Path(out) / suite / task
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if not (p.name.startswith(".demo_") and ".tmp-" in p.name) and \
                    not p.name.startswith(f"{FAILURES_FILE}.tmp-"):
                continue
            tree = p.is_dir() and not p.is_symlink()
            try:
                newest = max([p.lstat().st_mtime] + ([q.lstat().st_mtime for q in p.rglob("*")] if tree else []))
            except OSError:
                continue
            if now - newest < older_than_s:
                continue
            if tree:
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            if not p.exists():
                removed.append(p)
    return removed


def load_failures(out: str | Path, suite: str, task: str, seed: int | str) -> set[int]:
    """Init states where the expert already failed with this seed (or :meth:`GenerateConfig.attempts_key`;
    skipped on resume)."""
    p = Path(out) / suite / task / FAILURES_FILE
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        return {int(i) for i in data.get(str(seed), [])}
    except (OSError, ValueError, AttributeError, TypeError):
        return set()


def save_failures(out: str | Path, suite: str, task: str, seed: int | str, failed: set[int]) -> None:
    """Record failed init states (atomic replace, so an interrupted run leaves a valid file)."""
    d = Path(out) / suite / task
    d.mkdir(parents=True, exist_ok=True)
    p = d / FAILURES_FILE
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            data = {}
    except (OSError, ValueError):
        data = {}
    data[str(seed)] = sorted(failed)
    tmp = d / f"{FAILURES_FILE}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(data) + "\n", encoding="utf-8")
    os.replace(tmp, p)


class ReplayMismatch(RuntimeError):
    """Replaying a successful expert run with cameras did not reproduce the success."""


def _mat_to_quat_xyzw(mat: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w), w >= 0, of the (3, 3) rotation matrix ``mat`` (Shepperd)."""
    m = np.asarray(mat, dtype=np.float64).reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    q = np.asarray(q, dtype=np.float64)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def record_replay(env, actions: np.ndarray, init_state_index: int, suite: str,
                  labels: np.ndarray | None = None, generation: dict | None = None) -> Episode:
    """Re-run ``actions`` from ``init_state_index`` with cameras on and record the Episode.

    Also records every object's and fixture's world pose before each action (sorted names) as
    ``Episode.object_poses``: training-only ground truth, never a policy input.

    Args:
        actions: what the simulator executes, step by step.
        labels: the actions the Episode records (the expert's clean ones under action noise);
            default ``actions``.
        generation: how the demonstration was made, recorded with it (``EpisodeInfo.generation``).

    Raises:
        ReplayMismatch: the replay does not succeed at the last action.
    """
    env.set_rendering(True)
    obs = env.reset(init_state_index)
    T = len(actions)
    recorder = StepRecorder(env)
    success = False
    for t in range(T):
        recorder.add(obs)
        obs, _, success = env.step(actions[t])
        if success and t < T - 1:
            raise ReplayMismatch(f"{env.task_name} init {init_state_index}: replay succeeded at "
                                 f"step {t + 1}, the expert run at step {T}")
    if not success:
        raise ReplayMismatch(f"{env.task_name} init {init_state_index}: replay of {T} actions "
                             f"did not reach success")
    return recorder.episode(actions if labels is None else labels, suite, init_state_index, success=True,
                            generation=generation)


class StepRecorder:
    """Collects what a bag holds of one episode as it runs: the observation before every action (both
    cameras, proprio) and every object's and fixture's world pose (sorted names; training-only ground
    truth, never a policy input).

    Args:
        env: a LiberoEnv with cameras on.
    """

    def __init__(self, env):
        self.env = env
        self.frames: dict[str, list] = {k: [] for k in ("agentview", "wrist", "joint_pos", "gripper")}
        self.object_names = tuple(sorted(env.privileged()["objects"]))
        self.poses: list[np.ndarray] = []

    def __len__(self) -> int:
        return len(self.poses)

    def add(self, obs: dict) -> None:
        """Record the observation ``obs`` (the env's current state) before its action."""
        for k in self.frames:
            self.frames[k].append(obs[k])
        objects = (obs.get("privileged") or self.env.privileged())["objects"]
        pose = np.empty((len(self.object_names), 7), dtype=np.float64)  # xyz + quat xyzw per object
        for i, name in enumerate(self.object_names):
            pose[i, :3] = objects[name]["pos"]
            pose[i, 3:] = _mat_to_quat_xyzw(objects[name]["mat"])
        self.poses.append(pose)

    def episode(self, actions: np.ndarray, suite: str, init_state_index: int, success: bool,
                generation: dict | None = None) -> Episode:
        """The Episode of the recorded steps with ``actions`` (one per step) as its labels."""
        env, f = self.env, self.frames
        T = len(self)
        return Episode(
            agentview=np.stack(f["agentview"]), wrist=np.stack(f["wrist"]),
            joint_pos=np.stack(f["joint_pos"]).astype(np.float64),
            gripper=np.stack(f["gripper"]).astype(np.float64),
            actions=np.asarray(actions, dtype=np.float64).reshape(T, -1),
            stamps_ns=np.arange(T, dtype=np.int64) * load_contract().period_ns,
            info=EpisodeInfo(suite=suite, task=env.task_name, language=env.language,
                             init_state_index=int(init_state_index), success=bool(success),
                             render_detail=env.render_detail if env.cameras else "",
                             generation=dict(generation or {}) | (
                                 {"render_revision": RENDER_REVISION[env.render_detail]} if env.cameras else {})),
            object_poses=ObjectPoses(self.object_names, np.stack(self.poses)),
        ).validate(source=f"{suite}/{env.task_name}/demo_{init_state_index:03d}")


# ----------------------------------------------------------------------------- worker side
_ENV = None  # this process's simulator, reused across jobs of the same task


def _env_for(suite: str, task: str, image_size: int, cameras: bool, render_detail: str):
    global _ENV
    key = (suite, task, image_size, cameras, render_detail)
    if _ENV is not None and _ENV[0] == key:
        return _ENV[1]
    if _ENV is not None:
        _ENV[1].close()
    env = LiberoEnv(suite, task, image_size=image_size, cameras=cameras, render_detail=render_detail)
    _ENV = (key, env)
    return env


@dataclass
class AttemptResult:
    """What one (task, init state) job did."""

    task: str
    init_state_index: int
    success: bool
    steps: int
    written: Path | None = None
    note: str = ""
    seconds: float = 0.0


def run_attempt(suite: str, task: str, init_state_index: int, seed: int, image_size: int = IMAGE_SIZE,
                out: str | None = None, writer: Callable | None = None,
                cameras: bool = True, render_detail: str = RENDER_DETAIL,
                noise: ActionNoise | None = None, hold_jitter: int = 0) -> AttemptResult:
    """One expert attempt; with ``out`` set, a success is re-rendered and written as a bag.

    Runs in a worker process (or inline). ``writer(path, episode)`` defaults to
    ``robossm_ros.data.bag_write.write_episode``. Under ``noise`` the simulator executes the expert's
    action plus noise and the bag records the clean action (the label); the noise drawn for the
    attempt is recorded in the bag (``EpisodeInfo.generation``).
    """
    from robossm_ros.sim.experts import expert_for, run_expert  # deferred: the experts import mujoco

    t0 = time.perf_counter()
    env = _env_for(suite, task, image_size, cameras and out is not None, render_detail)
    if env.cameras:
        env.set_rendering(False)
    noise = noise or ActionNoise()
    rollout = run_expert(env, expert_for(env), init_state_index,
                         attempt_rng(seed, task, init_state_index), noise=noise,
                         noise_rng=attempt_rng(seed, task, init_state_index, stream="action_noise"),
                         hold_jitter=hold_jitter)
    result = AttemptResult(task, init_state_index, rollout.success, rollout.steps)
    if rollout.success and out is not None:
        generation = {"expert_seed": int(seed), "action_noise_sigma": round(rollout.noise_sigma, 6),
                      "action_noise_max": noise.sigma, "noise_schedule": noise.schedule,
                      "noise_dims": ARM_DIMS, "hold_jitter": int(hold_jitter)}
        try:
            episode = record_replay(env, rollout.applied, init_state_index, suite, labels=rollout.actions,
                                    generation=generation)
        except ReplayMismatch as exc:
            result.success, result.note = False, str(exc)
        else:
            if writer is None:
                writer = write_episode
            path = demo_path(out, suite, task, init_state_index)
            try:
                writer(path, episode)
            except FileExistsError:  # another run wrote the same demo meanwhile (bags are atomic): keep it
                result.note = f"{path.name} appeared while this attempt ran; kept the existing bag"
            result.written = path
        finally:
            env.set_rendering(False)
    result.seconds = time.perf_counter() - t0
    return result


def _close_worker_env() -> None:
    global _ENV
    if _ENV is not None:
        _ENV[1].close()
        _ENV = None


# ----------------------------------------------------------------------------- driver side
def _chosen_tasks(cfg) -> list[str]:
    """The tasks a config of ``suite``, ``tasks``, ``split`` runs, after checking its fields.

    Raises:
        KeyError: an unknown suite; FieldError / ValueError: a field outside its range, an unknown task.
    """
    suite = _suites.get_suite(cfg.suite)
    check_fields(cfg)
    if not cfg.tasks:
        return suite.tasks(cfg.split)
    unknown = [t for t in cfg.tasks if t not in suite.tasks("all")]
    if unknown:
        raise ValueError(f"tasks not in suite {cfg.suite!r}: {unknown}; its tasks: {suite.tasks('all')}")
    return list(cfg.tasks)


@dataclass
class RatesConfig:
    """``robossm demos rates`` settings: the expert's success per task (no cameras, nothing written)."""

    suite: str = option(help="project suite (see `robossm demos suites`)")
    tasks: list[str] | None = option(None, help="subset of the suite's task names (default: all of --split)")
    split: str = option("all", choices=_suites.SPLITS, help="which of the suite's tasks")
    init_states: int = option(20, range=(1, LIBERO_INIT_STATES), help="init states 0..N-1 per task")
    workers: int = option(1, range=(1, None), help="simulator processes (one env each)")
    seed: int = option(0, help="expert randomness seed (per attempt: seed, task, init state)")

    def __post_init__(self):
        self.tasks = _chosen_tasks(self)


@dataclass
class GenerateConfig:
    """``robossm demos generate`` settings (its options are these fields, robossm_ros/config.py)."""

    suite: str = option(help="project suite (see `robossm demos suites`)")
    out: Path | None = option(None, help="dataset root; bags go to OUT/<suite>/<task>/demo_<init:03d> "
                                         "(default: $ROBOSSM_DATA/demos)")
    per_task: int = option(10, range=(1, None), help="demos wanted per task (existing bags count)")
    tasks: list[str] | None = option(None, help="subset of the suite's task names (default: all of --split)")
    split: str = option("all", choices=_suites.SPLITS, help="which of the suite's tasks")
    workers: int = option(1, range=(1, None),
                          help="simulator processes (one env each); throughput grows about linearly up to one "
                               "per core")
    image_size: int = option(IMAGE_SIZE, range=IMAGE_SIZE_RANGE, help="camera resolution (square) in pixels")
    seed: int = option(0, help="expert randomness seed (per attempt: seed, task, init state)")
    max_init_states: int = option(LIBERO_INIT_STATES, range=(1, None),
                                  help="how many of the task's scenes may be tried (sampled scenes: at least "
                                       "2 x --per-task + 10)")
    scenes: str = option("libero", choices=SCENES,
                         help=f"libero: LIBERO's {LIBERO_INIT_STATES} fixed init states, the scenes evaluation "
                              "starts from; sampled: fresh scenes from the task's placement sampler (indices "
                              "1000+), e.g. prompt demos of a test task that leave every evaluation scene unused")
    render_detail: str = render_detail_option("in each bag")
    action_noise: float = option(0.0, metavar="SIGMA",
                                 help="DART: std of the Gaussian added to the 6 arm components of each executed "
                                      "action (action units, 1 = 5 cm / 0.5 rad per step; 0..1); the bag records "
                                      "the expert's clean action")
    noise_schedule: str = option("constant", choices=NOISE_SCHEDULES,
                                 help="constant: every demo uses SIGMA; uniform: each demo draws its own from "
                                      "U(0, SIGMA)")
    hold_jitter: int = option(0, range=(0, None), metavar="STEPS",
                              help="add up to STEPS random steps to each pause of the expert's script, so grasps "
                                   "close at more varied steps")

    @property
    def noise(self) -> ActionNoise:
        return ActionNoise(self.action_noise, self.noise_schedule)

    def attempts_key(self) -> str:
        """What an expert attempt's outcome depends on besides the scene: the seed, and the noise and
        jitter when set (the key of the known failures, so other settings retry those scenes)."""
        if self.action_noise == 0.0 and self.hold_jitter == 0:
            return str(self.seed)
        return f"{self.seed}|noise={self.action_noise}/{self.noise_schedule}|hold={self.hold_jitter}"

    def scene(self, k: int) -> int:
        """The scene index of the k-th candidate (0-based) of a task."""
        return k if self.scenes == "libero" else SAMPLED_SCENE_BASE + k

    def __post_init__(self):
        self.out = data_root() / "demos" if self.out is None else Path(self.out)
        self.tasks = _chosen_tasks(self)
        if self.scenes == "libero" and not self.per_task <= self.max_init_states <= LIBERO_INIT_STATES:
            raise ValueError(f"need 1 <= per_task ({self.per_task}) <= max_init_states ({self.max_init_states}) "
                             f"<= {LIBERO_INIT_STATES} (LIBERO has {LIBERO_INIT_STATES} init states per task; "
                             f"--scenes sampled draws more)")
        if self.scenes == "sampled":
            self.max_init_states = max(self.max_init_states, 2 * self.per_task + 10)
        ActionNoise(self.action_noise, self.noise_schedule)  # raises naming a bad sigma


@dataclass
class TaskStats:
    """Per-task outcome of a generation or rates run."""

    task: str
    existing: int = 0
    attempts: int = 0
    successes: int = 0
    written: int = 0
    lengths: list[int] = field(default_factory=list)
    failed_inits: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def mean_length(self) -> float:
        return float(np.mean(self.lengths)) if self.lengths else float("nan")

    @property
    def rate(self) -> float:
        return self.successes / self.attempts if self.attempts else float("nan")


class _Runner:
    """Runs jobs inline (workers=1) or on a spawn process pool, one env per process."""

    def __init__(self, workers: int):
        self.pool = None
        if workers > 1:
            os.environ.setdefault("MUJOCO_GL", "egl")  # inherited by spawned workers
            self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                            initializer=die_with_parent, initargs=(os.getpid(),))
        self.workers = workers

    def submit(self, fn, *args, **kwargs) -> Future:
        if self.pool is not None:
            return self.pool.submit(fn, *args, **kwargs)
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - surfaced by result()
            f.set_exception(exc)
        return f

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
        else:
            _close_worker_env()


def _progress(total: int, desc: str, enabled: bool):
    return tqdm(total=total, desc=desc, unit="demo", disable=not enabled, dynamic_ncols=True)


def generate(cfg: GenerateConfig, writer: Callable | None = None, progress: bool = True
             ) -> list[TaskStats]:
    """Generate ``cfg.per_task`` demos for each task (resuming: existing bags are kept).

    Args:
        cfg: the settings.
        writer: ``(path, Episode) -> None``; default ``bag_write.write_episode``. With workers > 1
            it must be picklable (a module-level function).
        progress: show a tqdm bar.

    Returns:
        one :class:`TaskStats` per task, in ``cfg.tasks`` order.

    A run starts by removing the temporaries a killed run left behind (:func:`clean_stale_temporaries`).
    """
    stale = clean_stale_temporaries(cfg.out, cfg.suite, list(cfg.tasks))
    if stale:  # a killed run's half-written bags: never read (hidden), but nothing else removes them
        print(f"[demos] removed {len(stale)} stale temporary file(s) of an interrupted run, e.g. {stale[0]}",
              flush=True)
    stats = {t: TaskStats(t) for t in cfg.tasks}
    state = {}
    for t in cfg.tasks:
        have = existing_demos(cfg.out, cfg.suite, t)
        failed = load_failures(cfg.out, cfg.suite, t, cfg.attempts_key()) - have
        stats[t].existing = len(have)
        state[t] = {"have": have, "failed": failed, "next": 0, "flight": 0, "ok": len(have)}
    need_total = sum(max(cfg.per_task - s["ok"], 0) for s in state.values())
    runner = _Runner(cfg.workers)
    bar = _progress(need_total, f"demos {cfg.suite}", progress)
    flight: dict[Future, str] = {}
    try:
        while True:
            # keep every worker busy; tasks are filled in order, so a worker switches env rarely
            for t in cfg.tasks:
                s = state[t]
                while len(flight) < cfg.workers and s["ok"] + s["flight"] < cfg.per_task:
                    while s["next"] < cfg.max_init_states and (
                            cfg.scene(s["next"]) in s["have"] or cfg.scene(s["next"]) in s["failed"]):
                        s["next"] += 1
                    if s["next"] >= cfg.max_init_states:
                        break
                    f = runner.submit(run_attempt, cfg.suite, t, cfg.scene(s["next"]), cfg.seed,
                                      cfg.image_size, str(cfg.out), writer, render_detail=cfg.render_detail,
                                      noise=cfg.noise, hold_jitter=cfg.hold_jitter)
                    flight[f] = t
                    s["next"] += 1
                    s["flight"] += 1
                if len(flight) >= cfg.workers:
                    break
            if not flight:
                break
            done, _ = wait(list(flight), return_when=FIRST_COMPLETED)
            for f in done:
                t = flight.pop(f)
                s, st = state[t], stats[t]
                s["flight"] -= 1
                r: AttemptResult = f.result()
                st.attempts += 1
                st.seconds += r.seconds
                if r.success and r.written is not None:
                    s["ok"] += 1
                    st.successes += 1
                    st.written += 1
                    st.lengths.append(r.steps)
                    bar.update(1)
                else:
                    st.failed_inits.append(r.init_state_index)
                    if r.note:
                        st.notes.append(r.note)
                    s["failed"].add(r.init_state_index)
                    save_failures(cfg.out, cfg.suite, t, cfg.attempts_key(), s["failed"])
                bar.set_postfix(task=t[:24], attempts=sum(x.attempts for x in stats.values()))
    finally:
        bar.close()
        runner.close()
    for st in stats.values():
        st.failed_inits.sort()
    return [stats[t] for t in cfg.tasks]


def expert_rates(cfg: RatesConfig, progress: bool = True) -> list[TaskStats]:
    """Expert success per task over init states ``0 .. cfg.init_states-1`` (no cameras, no bags).

    Returns:
        one :class:`TaskStats` per task (attempts, successes, lengths, failed_inits).
    """
    suite, tasks, workers, seed = cfg.suite, cfg.tasks, cfg.workers, cfg.seed
    stats = {t: TaskStats(t) for t in tasks}
    jobs = [(t, i) for t in tasks for i in range(cfg.init_states)]
    runner = _Runner(workers)
    bar = tqdm(total=len(jobs), desc=f"expert {suite}", unit="ep", disable=not progress,
               dynamic_ncols=True)
    flight: dict[Future, str] = {}
    try:
        while jobs or flight:
            while jobs and len(flight) < workers:
                t, i = jobs.pop(0)
                flight[runner.submit(run_attempt, suite, t, i, seed, cameras=False)] = t
            done, _ = wait(list(flight), return_when=FIRST_COMPLETED)
            for f in done:
                t = flight.pop(f)
                r: AttemptResult = f.result()
                st = stats[t]
                st.attempts += 1
                st.seconds += r.seconds
                if r.success:
                    st.successes += 1
                    st.lengths.append(r.steps)
                else:
                    st.failed_inits.append(r.init_state_index)
                bar.update(1)
    finally:
        bar.close()
        runner.close()
    for st in stats.values():
        st.failed_inits.sort()
    return [stats[t] for t in tasks]


def format_generate_table(stats: list[TaskStats]) -> str:
    """The per-task table printed after ``robossm demos generate``."""
    w = max([len(s.task) for s in stats] + [4])
    lines = [f"{'task':{w}}  existing  attempts  successes  written  mean_len  failed_inits"]
    for s in stats:
        ml = f"{s.mean_length:.0f}" if s.lengths else "-"
        lines.append(f"{s.task:{w}}  {s.existing:8d}  {s.attempts:8d}  {s.successes:9d}  "
                     f"{s.written:7d}  {ml:>8}  {s.failed_inits if s.failed_inits else '-'}")
    tot = [sum(getattr(s, k) for s in stats)
           for k in ("existing", "attempts", "successes", "written")]
    lines.append(f"{'total':{w}}  {tot[0]:8d}  {tot[1]:8d}  {tot[2]:9d}  {tot[3]:7d}")
    return "\n".join(lines)


def format_rates_table(suite: str, stats: list[TaskStats]) -> str:
    """The per-task expert success table printed by ``robossm demos rates``."""
    split = _suites.get_suite(suite)
    w = max([len(s.task) for s in stats] + [4])
    lines = [f"{'task':{w}}  split  success  rate    mean_len  failed_inits"]
    for s in stats:
        which = "test" if s.task in split.test_tasks else "train"
        ml = f"{s.mean_length:.0f}" if s.lengths else "-"
        lines.append(f"{s.task:{w}}  {which:5}  {s.successes:3d}/{s.attempts:<3d}  "
                     f"{100 * s.rate:5.1f}%  {ml:>8}  {s.failed_inits if s.failed_inits else '-'}")
    a, k = sum(s.attempts for s in stats), sum(s.successes for s in stats)
    lines.append(f"{'total':{w}}         {k:3d}/{a:<3d}  {100 * k / max(a, 1):5.1f}%")
    return "\n".join(lines)
