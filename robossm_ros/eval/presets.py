"""The paper's experiments as named evaluation presets.

A preset fixes the suite, the grid of prompt sizes / time dilations / gammas and which of them is the
plot's x axis. The checkpoints are the caller's (``--checkpoint LABEL=PATH``, one per curve): e.g.
``robossm=runs/robossm_n2/last icrt=runs/icrt_n2/last`` for the N_test sweep, or one checkpoint per
N_train for the N_train sweep (labels like ``robossm@2``). Every preset writes episodes.jsonl,
summary.csv, grasp.csv (where the gripper first closed, robossm_ros/eval/grasp.py) and plot.png under
results/<preset>/. The prompt swap (``libero_object_prompt_swap``, robossm_ros/eval/swap.py) runs
training scenes instead of unseen tasks, its --bags being the training bags.
"""
from __future__ import annotations

from dataclasses import dataclass

from robossm_ros.sim.suites import DEFAULT_SUITE


@dataclass(frozen=True)
class Preset:
    """One experiment.

    Attributes:
        suite: task suite (its test split is evaluated).
        x: the swept variable on the plot: prompt_demos | dilation | gamma | label.
        prompt_demos, dilation, gamma: the grid (product over all three).
        title: plot title (the paper figure it reproduces).
        match_train: N_test = the checkpoint's own N_train (in-distribution, Fig. 7).
        tsne: latent t-SNE plots (prompt vs. rollout) of the first this-many episodes of each point.
        split: the suite's split evaluated (test: unseen tasks; train: the prompt swap's seen scenes).
        prompt_swap: every task run with its own and with another task's prompt from the same scene
            (robossm_ros/eval/swap.py); curves ``<label>_right`` / ``<label>_wrong``.
        tasks_per_scene: evaluate the first this-many tasks of each scene (0: all), prompt swap only.
        episodes, seeds: defaults of --episodes / --seeds (the paper's: 20 episodes, seeds 0,1,2).

    How an episode is scored (0/1, or partial credit) is the suite's (robossm_ros.sim.suites).
    """

    suite: str
    x: str
    title: str
    prompt_demos: tuple[int, ...] = (2,)
    dilation: tuple[int, ...] = (1,)
    gamma: tuple[float, ...] = (1.0,)
    match_train: bool = False
    tsne: int = 0
    notes: str = ""
    split: str = "test"
    prompt_swap: bool = False
    tasks_per_scene: int = 0
    episodes: int = 20
    seeds: tuple[int, ...] = (0, 1, 2)


PLAIN = Preset(DEFAULT_SUITE, "prompt_demos", "evaluation")
"""The evaluation without --preset: the default suite's unseen tasks on the grid of Preset's defaults (its
x axis is the option swept, see robossm_ros/eval/cli.py)."""

PRESETS: dict[str, Preset] = {
    "libero_object_ntest_sweep": Preset(
        "libero_object", "prompt_demos", "Fig. 3: N_test sweep at N_train = 2 (LIBERO-Object, unseen tasks)",
        prompt_demos=(1, 2, 4, 8, 16, 32)),
    "libero_object_ambiguous_ntest_sweep": Preset(
        "libero_object_ambiguous", "prompt_demos",
        "N_test sweep at N_train = 2, trained on task-ambiguous scenes (LIBERO-Object, unseen tasks)",
        prompt_demos=(1, 2, 4, 8, 16, 32),
        notes="the same two unseen tasks and scenes as libero_object_ntest_sweep; checkpoints trained on "
              "libero_object_ambiguous, where only the prompt tells the task"),
    "libero_object_ntrain_sweep_ntest8": Preset(
        "libero_object", "label", "Fig. 4: N_train sweep {1,2,4,8} at N_test = 8",
        prompt_demos=(8,), notes="one checkpoint per N_train, labelled e.g. robossm@4"),
    "libero_object_ntrain_sweep_ntest32": Preset(
        "libero_object", "label", "Fig. 5: N_train sweep {1,2,4,8} at N_test = 32", prompt_demos=(32,)),
    "libero_object_time_dilation": Preset(
        "libero_object", "dilation", "Fig. 6: time dilation of the prompt (each frame repeated alpha times)",
        prompt_demos=(2,), dilation=(1, 2, 4, 8, 16)),
    "libero_object_in_distribution": Preset(
        "libero_object", "label", "Fig. 7: in-distribution prompt length, N_test = N_train",
        match_train=True),
    "libero_object_beta_scaling": Preset(
        "libero_object", "gamma", "Fig. 8: test-time beta-scaling (gamma)", prompt_demos=(8,),
        gamma=(0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)),
    "libero_object_latent_tsne": Preset(
        "libero_object", "prompt_demos", "Fig. 9: latent t-SNE of prompt vs. predicted trajectory",
        prompt_demos=(4,), tsne=2),
    "libero_object_mtl": Preset(
        "libero_object", "label", "Table II: ICIL vs multi-task (MTL) with and without language",
        prompt_demos=(4,), notes="MTL checkpoints use no prompt; N_test applies to ICIL checkpoints only"),
    "libero_object_prompt_swap": Preset(
        "libero_object_ambiguous", "prompt_demos",
        "Prompt swap: a training scene with its own task's vs another task's prompt (LIBERO-Object scenes)",
        prompt_demos=(2,), split="train", prompt_swap=True, tasks_per_scene=2, episodes=10, seeds=(0,),
        notes="--bags is the TRAINING bag root (prompts are training demos of the right / wrong task); "
              "episodes start from init states no demo of the scene used"),
    "libero_long": Preset(
        "libero_long", "label", "Table I: LIBERO-Long with partial credit (0.5 per object placed)",
        prompt_demos=(4,)),
}


def get_preset(name: str) -> Preset:
    """Raises: KeyError naming the known presets."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]
