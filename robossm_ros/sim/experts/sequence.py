"""Several sub-goals in one episode (LIBERO-Long "put both ...", "close the drawer and ...")."""
from __future__ import annotations

from typing import Callable

import numpy as np

from robossm_ros.sim.experts.base import GRIPPER_OPEN, Expert

_IDLE = np.array([0, 0, 0, 0, 0, 0, GRIPPER_OPEN], float)


class GoalSequence(Expert):
    """Run one sub-expert per goal predicate, in order, each until its predicate holds.

    Args:
        env, rng: see :class:`~robossm_ros.sim.experts.base.Expert`.
        steps: ``[(factory(env, rng) -> Expert, predicate), ...]``; a step whose predicate
            already holds is skipped; a sub-expert that ends without its predicate holding
            makes the whole attempt give up.
    """

    def __init__(self, env, rng: np.random.Generator,
                 steps: list[tuple[Callable, tuple[str, ...]]]):
        super().__init__(env, rng)
        self.pending = list(steps)
        self.sub: Expert | None = None
        self.pred: tuple[str, ...] | None = None

    def holds(self, pred) -> bool:
        return bool(self.env.raw._eval_predicate(list(pred)))

    def act(self, obs: dict) -> np.ndarray:
        for _ in range(len(self.pending) + 2):
            if self.sub is None:
                if not self.pending:
                    self.gave_up = True
                    return _IDLE.copy()
                factory, self.pred = self.pending.pop(0)
                if self.holds(self.pred):
                    continue
                self.sub = factory(self.env, self.rng)
                self.sub.hold_jitter = self.hold_jitter
            a = self.sub.act(obs)
            if not self.sub.done:
                return a
            if not self.holds(self.pred):
                self.gave_up = True
                return a
            self.sub = None
        self.gave_up = True
        return _IDLE.copy()
