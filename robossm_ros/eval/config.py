"""The settings of ``robossm eval``'s ways (in process, ``--offline``): dataclasses, their fields the options.

A field several ways hold (``suite``, ``prompt_demos``, ...) is one option of ``robossm eval``; each way's
own default applies when it is not given (robossm_ros/eval/cli.py). Each config is what its run records
as ``config.json``.
"""
from __future__ import annotations

from dataclasses import dataclass

from robossm_ros.config import Range, check_fields, option
from robossm_ros.eval.presets import PLAIN
from robossm_ros.sim.render_detail import render_detail_option
from robossm_ros.sim.suites import DEFAULT_SUITE

OTHER_PROMPTS = ("task", "scene")
GAMMA_RANGE = Range(0, 1, lo_open=True)
"""Test-time beta-scaling gammas a policy takes (robossm_ros.models.policy checks the same when scaling)."""


def checkpoints():
    """The field of the checkpoints a way evaluates, each a curve."""
    return option([], repeat=True, metavar="[LABEL=]PATH",
                  help="checkpoint to evaluate (repeat for several curves; LABEL defaults to the model type)")


def _csv(values) -> str:
    return ",".join(map(str, values))


@dataclass
class EvalConfig:
    """Rollouts of checkpoints in LIBERO, in this process (or its simulator workers); or their reports.

    A field left None takes the preset's value, or without ``--preset`` the one of
    :data:`robossm_ros.eval.presets.PLAIN`.
    """

    checkpoint: list[str] = checkpoints()
    bags: str | None = option(None, help="directory of the test tasks' demonstration bags (the prompt pool)")
    suite: str | None = option(None, help=f"suite whose test split is evaluated (default: the preset's, or "
                                          f"{PLAIN.suite})")
    tasks: list[str] | None = option(None, help="tasks to evaluate (default: the suite's test split)")
    prompt_demos: list[int] | None = option(None, sep=",", metavar="N[,N...]", range=(0, None),
                                            help=f"N_test values, e.g. 1,2,4 (default: the preset's, or "
                                                 f"{_csv(PLAIN.prompt_demos)})")
    gamma: list[float] | None = option(None, sep=",", range=GAMMA_RANGE, metavar="G[,G...]",
                                       help=f"beta-scaling gammas, e.g. 0.6,1.0 (default: the preset's, or "
                                            f"{_csv(PLAIN.gamma)})")
    prompt_average: bool = option(False, help="fold an N_test-demo prompt in with beta scaled by N_train / N_test "
                                              "(when N_test > N_train; the control steps keep --gamma): the prompt "
                                              "as an average of its demos (robossm_ros.models.conditioning)")
    episodes: int | None = option(None, range=(1, None), metavar="K",
                                  help=f"episodes per task per point (default: the preset's, or "
                                       f"{PLAIN.episodes}, the paper's)")
    max_steps: int | None = option(None, help="episode limit (default: the suite's)")
    render_detail: str = render_detail_option("with every episode")
    device: str = option("cpu", help="torch device")
    threads: int | None = option(None, help="torch threads per simulator process (default: cores / workers)")
    out: str | None = option(None, help="results directory (default: results/<preset>; re-running resumes)")
    report: str | None = option(None, metavar="DIR", help="only summarise DIR/episodes.jsonl")
    preset: str | None = option(None, help="a named experiment (see robossm_ros/eval/presets.py)")
    dilation: list[int] | None = option(None, sep=",", range=(1, None), metavar="A[,A...]",
                                        help=f"time dilation alphas, e.g. 1,2,4 (default: the preset's, or "
                                             f"{_csv(PLAIN.dilation)})")
    seeds: list[int] | None = option(None, sep=",", metavar="S[,S...]",
                                     help=f"evaluation seeds (prompt draw, init states) (default: the preset's, or "
                                          f"{_csv(PLAIN.seeds)})")
    workers: int = option(1, range=(1, None), help="simulator processes")
    grasp_report: str | None = option(None, metavar="DIR",
                                      help="only tally DIR/episodes.jsonl by where the gripper first closed "
                                           "(DIR/grasp.csv)")
    init_states: str | None = option(None, metavar="RANGE",
                                     help="prompt swap: the init states episodes start from, e.g. 40-49 (less any a "
                                          "training demo of the scene used; default: those above the highest used)")
    tasks_per_scene: int | None = option(None, range=(0, None), metavar="K",
                                         help="prompt swap: the first K tasks of each scene (0: all; default: the "
                                              "preset's)")
    videos: int = option(0, range=(0, None), metavar="K",
                         help="write an agentview GIF of the first K episodes of each point (OUT/videos/)")
    tsne: int = option(0, range=(0, None), metavar="K",
                       help="latent t-SNE plot, prompt vs rollout, of the first K episodes of each point "
                            "(OUT/tsne/; Fig. 9); 0 = the preset's")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class OfflineConfig:
    """The prompted action error on recorded demos, no simulator (:mod:`robossm_ros.eval.offline`)."""

    checkpoint: list[str] = checkpoints()
    bags: str | None = option(None, help="directory of the demonstration bags (queries and prompts)")
    suite: str = option(DEFAULT_SUITE, help="suite whose tasks are evaluated")
    tasks: list[str] | None = option(None, help="tasks to evaluate (default: the suite's test split; --other-prompt "
                                                "scene: its training tasks with bags)")
    prompt_demos: list[int] = option([1, 2, 4, 8, 16, 31], sep=",", metavar="N[,N...]", range=(1, None),
                                     help="prompt sizes N")
    seed: int = option(0, help="the query and prompt draw")
    threads: int = option(1, help="torch threads")
    out: str | None = option(None, help="results directory (default: results/libero_object_offline, "
                                        "..._offline_same_scene with --other-prompt scene)")
    report: str | None = option(None, metavar="DIR", help="only summarise DIR/queries.csv")
    queries: int = option(4, range=(1, None), help="held-out query demonstrations per task")
    other_prompt: str = option("task", choices=OTHER_PROMPTS,
                               help="the control prompt: another (unseen) task's, or another task's OF THE SAME "
                                    "SCENE (training scenes of e.g. libero_object_ambiguous; tasks default to the "
                                    "suite's training tasks with bags)")
    query_init_states: str | None = option(None, metavar="RANGE",
                                           help="draw the queries among the bags from these init states, e.g. 12-19 "
                                                "(demos the checkpoint was not trained on)")

    def __post_init__(self) -> None:
        check_fields(self)
