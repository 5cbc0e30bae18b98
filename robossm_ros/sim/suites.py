"""The project's task suites (``suites.yaml``): LIBERO task names, train/test split, max steps.

The YAML is the single source; this module loads and validates it (without importing LIBERO)
and answers the questions the rest of the code asks: which LIBERO benchmark a suite lives in,
its episode limit, its tasks per split, how an episode is scored.
"""
from __future__ import annotations

import contextlib
import functools
import io
from dataclasses import dataclass
from pathlib import Path

import yaml

from robossm_ros.sim.scene_tasks import (MAX_LAYOUT, bddl_path, parse_scene_task, scene_task_name,
                                         target_of)

SUITES_FILE = Path(__file__).with_name("suites.yaml")
SPLITS = ("train", "test", "all")
DEFAULT_SUITE = "libero_object"

# Episode limits used by the LIBERO community per benchmark (for suites given by benchmark name).
LIBERO_MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300,
                    "libero_10": 520, "libero_90": 400}


@dataclass(frozen=True)
class HeldOutTask:
    """A held-out task and the reason it was chosen."""

    task: str
    """Exact LIBERO task name."""
    why: str
    """What makes it unseen (an object or target no training task shows)."""


@dataclass(frozen=True)
class Suite:
    """One suite of ``suites.yaml``."""

    name: str
    """Project suite name, e.g. ``"libero_object"``, ``"kitchen"``."""
    benchmark: str
    """LIBERO benchmark holding the tasks (``libero_object``, ``libero_90``, ``libero_10``)."""
    max_steps: int
    """Episode limit in control steps (20 Hz)."""
    train: tuple[str, ...]
    """Training task names (may be empty when ``train_suite`` provides them)."""
    test: tuple[HeldOutTask, ...]
    """Held-out evaluation tasks."""
    description: str = ""
    """One paragraph for humans."""
    partial_credit: bool = False
    """Score episodes by the fraction of goal predicates met (LIBERO-Long) instead of 0/1."""
    train_suite: str | None = None
    """Suite whose training tasks a policy evaluated on this suite trains on."""
    layouts: int = 0
    """How many extra layouts of each LIBERO-Object scene task in ``train`` are trained on too
    (:mod:`robossm_ros.sim.scene_tasks`: the same items dealt to other places); ``train`` already holds
    them, after the listed tasks."""

    @property
    def test_tasks(self) -> tuple[str, ...]:
        return tuple(t.task for t in self.test)

    def tasks(self, split: str = "all") -> list[str]:
        """Task names of ``split`` (``"train"``, ``"test"`` or ``"all"``: train then test).

        Raises:
            ValueError: unknown split.
        """
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if split == "train":
            return list(self.train)
        if split == "test":
            return list(self.test_tasks)
        return list(self.train) + list(self.test_tasks)

    def why(self, task: str) -> str:
        """The reason a test task was held out (empty for training tasks)."""
        return next((t.why for t in self.test if t.task == task), "")


def _fail(path: Path, where: str, msg: str):
    raise ValueError(f"{path}: {where}: {msg}")


def _str_list(path: Path, where: str, value) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        _fail(path, where, f"expected a list of task-name strings, got {value!r}")
    return tuple(value)


def _layout_tasks(train: tuple[str, ...], layouts: int) -> list[str]:
    """Layouts 1..``layouts`` of every listed task, layout by layout (each must be a LIBERO-Object
    style task or a scene task of the shipped layout)."""
    out = []
    for k in range(1, layouts + 1):
        for task in train:
            derived = parse_scene_task(task)
            if derived is not None and derived.layout:
                raise ValueError(f"{task!r} is a layout already; list shipped-layout tasks only")
            target = target_of(task)
            if target is None:
                raise ValueError(f"{task!r} is not a LIBERO-Object style pick-and-place task")
            out.append(scene_task_name(derived.base_task if derived else task, target[:-2], k))
    return out


def parse_suites(data, path: Path = SUITES_FILE) -> dict[str, Suite]:
    """Validate the parsed YAML document and build the suites.

    Raises:
        ValueError: naming the file, the suite / field and what was expected (missing fields,
            wrong types, duplicate tasks, train and test overlapping, unknown train_suite).
    """
    if not isinstance(data, dict) or "suites" not in data:
        _fail(path, "top level", "expected a mapping with a 'suites' key")
    if data.get("version") != 1:
        _fail(path, "version", f"expected 1, got {data.get('version')!r}")
    raw = data["suites"]
    if not isinstance(raw, dict) or not raw:
        _fail(path, "suites", "expected a non-empty mapping of suite name -> suite")
    allowed = {"benchmark", "max_steps", "train", "test", "description", "partial_credit",
               "train_suite", "layouts"}
    suites: dict[str, Suite] = {}
    for name, s in raw.items():
        where = f"suite {name!r}"
        if not isinstance(s, dict):
            _fail(path, where, f"expected a mapping, got {type(s).__name__}")
        unknown = set(s) - allowed
        if unknown:
            _fail(path, where, f"unknown fields {sorted(unknown)}; allowed: {sorted(allowed)}")
        for key in ("benchmark", "max_steps", "test"):
            if key not in s:
                _fail(path, where, f"missing field {key!r}")
        if not isinstance(s["benchmark"], str) or s["benchmark"] not in LIBERO_MAX_STEPS:
            _fail(path, f"{where}.benchmark",
                  f"expected one of {sorted(LIBERO_MAX_STEPS)}, got {s['benchmark']!r}")
        if not isinstance(s["max_steps"], int) or isinstance(s["max_steps"], bool) \
                or s["max_steps"] <= 0:
            _fail(path, f"{where}.max_steps", f"expected a positive int, got {s['max_steps']!r}")
        train = _str_list(path, f"{where}.train", s.get("train"))
        layouts = s.get("layouts", 0)
        if not isinstance(layouts, int) or isinstance(layouts, bool) or not 0 <= layouts <= MAX_LAYOUT:
            _fail(path, f"{where}.layouts", f"expected an int in [0, {MAX_LAYOUT}], got {layouts!r}")
        if layouts:
            try:
                train = train + tuple(_layout_tasks(train, layouts))
            except ValueError as exc:
                _fail(path, f"{where}.layouts", str(exc))
        tests = s["test"]
        if not isinstance(tests, list) or not tests:
            _fail(path, f"{where}.test", "expected a non-empty list of {task, why} entries")
        test = []
        for i, t in enumerate(tests):
            if not isinstance(t, dict) or set(t) != {"task", "why"} \
                    or not isinstance(t["task"], str) or not isinstance(t["why"], str) \
                    or not t["why"].strip():
                _fail(path, f"{where}.test[{i}]",
                      f"expected {{task: <name>, why: <non-empty reason>}}, got {t!r}")
            test.append(HeldOutTask(t["task"], " ".join(t["why"].split())))
        names = list(train) + [t.task for t in test]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            _fail(path, where, f"tasks listed more than once: {dupes}")
        suites[name] = Suite(
            name=name, benchmark=s["benchmark"], max_steps=s["max_steps"], train=train,
            test=tuple(test), description=" ".join(str(s.get("description", "")).split()),
            partial_credit=bool(s.get("partial_credit", False)),
            train_suite=s.get("train_suite"), layouts=layouts)
    for suite in suites.values():
        if suite.train_suite is not None:
            if suite.train_suite not in suites:
                _fail(path, f"suite {suite.name!r}.train_suite",
                      f"unknown suite {suite.train_suite!r}; known: {sorted(suites)}")
            overlap = set(suite.test_tasks) & set(suites[suite.train_suite].train)
            if overlap:
                _fail(path, f"suite {suite.name!r}",
                      f"test tasks also train tasks of {suite.train_suite!r}: {sorted(overlap)}")
        elif not suite.train:
            _fail(path, f"suite {suite.name!r}", "no train tasks and no train_suite")
    return suites


@functools.lru_cache(maxsize=4)
def _load_cached(path: str) -> dict[str, Suite]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"suites file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from exc
    return parse_suites(data, p)


def load_suites(path: str | Path | None = None) -> dict[str, Suite]:
    """All suites of ``suites.yaml`` (or another file), validated.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: the file is malformed (see :func:`parse_suites`).
    """
    return dict(_load_cached(str(Path(path) if path else SUITES_FILE)))


def suite_names() -> list[str]:
    return list(load_suites())


def get_suite(name: str) -> Suite:
    """The suite called ``name``.

    Raises:
        KeyError: unknown suite (lists the known ones).
    """
    suites = load_suites()
    if name not in suites:
        raise KeyError(f"unknown suite {name!r}; known suites: {sorted(suites)} "
                       f"(see {SUITES_FILE})")
    return suites[name]


def list_tasks(suite: str, split: str = "all") -> list[str]:
    """Task names of a suite's split (``"train"``, ``"test"``, ``"all"``)."""
    return get_suite(suite).tasks(split)


def benchmark_name(suite: str) -> str:
    """LIBERO benchmark of a project suite; a LIBERO benchmark name maps to itself.

    Raises:
        KeyError: neither a project suite nor a LIBERO benchmark with a known step limit.
    """
    suites = load_suites()
    if suite in suites:
        return suites[suite].benchmark
    if suite in LIBERO_MAX_STEPS:
        return suite
    raise KeyError(f"unknown suite {suite!r}; project suites: {sorted(suites)}; "
                   f"LIBERO benchmarks: {sorted(LIBERO_MAX_STEPS)}")


def max_steps(suite: str) -> int:
    """Episode limit of a project suite or LIBERO benchmark."""
    suites = load_suites()
    if suite in suites:
        return suites[suite].max_steps
    return LIBERO_MAX_STEPS[benchmark_name(suite)]


def uses_partial_credit(suite: str) -> bool:
    """Whether ``suite`` scores by the fraction of goal predicates met (LIBERO-Long); False for a plain
    LIBERO benchmark name."""
    suites = load_suites()
    return bool(suites[suite].partial_credit) if suite in suites else False


def episode_score(goal_progress: list[bool], partial_credit: bool, success: bool | None = None) -> float:
    """Score of one episode from its final goal-predicate truth values: the one rule both evaluations
    (in process and over ROS) apply.

    Args:
        goal_progress: one bool per goal predicate (``LiberoEnv.goal_progress()``); only read with
            ``partial_credit`` when ``success`` is given, so it may then be ``[]`` otherwise.
        partial_credit: LIBERO-Long style: the fraction that hold (0.5 per placed object of a
            two-object task); otherwise 1.0 only when all hold.
        success: LIBERO's own goal check at the episode's end (all goal predicates hold), what the
            rollouts record; when given it is the score without partial credit, and with partial
            credit for a task whose goal lists no predicate.

    Raises:
        ValueError: empty progress list and no ``success``.
    """
    if partial_credit and goal_progress:
        return sum(map(bool, goal_progress)) / len(goal_progress)
    if success is not None:
        return float(success)
    if not goal_progress:
        raise ValueError("goal_progress is empty: a LIBERO task has at least one goal predicate")
    return float(all(goal_progress))


def _shipped_scene_task(benchmark: str, task: str, names: set[str]) -> bool:
    """Whether ``task`` is a scene task of an existing LIBERO task with its BDDL file shipped."""
    derived = parse_scene_task(task)
    return derived is not None and derived.base_task in names and bddl_path(benchmark, task).is_file()


def validate_against_libero(suites: dict[str, Suite] | None = None) -> None:
    """Check every task name exists in its LIBERO benchmark (imports LIBERO; slow-ish, ~2 s).

    Raises:
        ValueError: naming the suite and the unknown task names.
    """
    from libero.libero import benchmark  # deferred: LIBERO (robosuite, mujoco) only for this check

    suites = suites or load_suites()
    for suite in suites.values():
        with contextlib.redirect_stdout(io.StringIO()):
            names = set(benchmark.get_benchmark(suite.benchmark)().get_task_names())
        missing = [t for t in suite.tasks("all") if t not in names and not _shipped_scene_task(
            suite.benchmark, t, names)]
        if missing:
            raise ValueError(f"{SUITES_FILE}: suite {suite.name!r}: tasks not in LIBERO benchmark "
                             f"{suite.benchmark!r}: {missing}")
