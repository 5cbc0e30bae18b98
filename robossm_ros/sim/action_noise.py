"""Noise on the actions a scripted expert executes, its clean actions kept as the labels (DART).

Laskey et al. 2017 ("DART: Noise Injection for Robust Imitation Learning"): demonstrations recorded
while the executed action is perturbed visit states off the expert's path, and a feedback expert's
label there says how to get back. The experts here servo towards targets recomputed every step, so
their labels stay right off the demonstrated path. Lives outside ``sim.experts`` so that demo
configuration imports no simulator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NOISE_SCHEDULES = ("constant", "uniform")
ARM_DIMS = 6  # the OSC_POSE part of an action; the gripper command is never perturbed


@dataclass(frozen=True)
class ActionNoise:
    """Noise on the action the simulator executes, the expert's clean action kept as the label (DART,
    Laskey et al. 2017): the demonstrations then visit states off the expert's path, and since the
    experts servo towards targets recomputed every step, their labels there say how to get back.

    Args:
        sigma: standard deviation of the Gaussian added to each of the 6 arm components, in action
            units (1 = 5 cm / 0.5 rad per step); the sum is clipped to [-1, 1].
        schedule: ``constant``: every demonstration uses ``sigma``; ``uniform``: each draws its own
            from U(0, sigma), so the set mixes nearly clean and noisy demonstrations.

    Raises:
        ValueError: sigma outside [0, 1] or an unknown schedule.
    """

    sigma: float = 0.0
    schedule: str = "constant"

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"action noise sigma must be in [0, 1] (action units), got {self.sigma}")
        if self.schedule not in NOISE_SCHEDULES:
            raise ValueError(f"noise schedule must be one of {', '.join(NOISE_SCHEDULES)}, got {self.schedule!r}")

    def demo_sigma(self, rng: np.random.Generator) -> float:
        """This demonstration's standard deviation."""
        return self.sigma if self.schedule == "constant" else float(rng.uniform(0.0, self.sigma))

    def perturb(self, action: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
        """The executed action: ``action`` plus noise of ``sigma`` on the arm components, clipped."""
        if sigma == 0.0:
            return action
        noise = np.zeros_like(action)
        noise[:ARM_DIMS] = rng.normal(0.0, sigma, ARM_DIMS)
        return np.clip(action + noise, -1.0, 1.0)
