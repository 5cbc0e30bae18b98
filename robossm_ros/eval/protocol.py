"""The evaluation protocol: which prompt, which init states, and a resumable results file.

A *point* is one (model, checkpoint, task, N_test, time dilation, gamma, seed) combination. For a
point, the prompt is N_test demonstration bags of the task drawn with the seed from the pool of
that task's bags; the episodes start from LIBERO init states that no prompt bag of the pool came
from (so the policy is never shown the very scene it is tested on), in a seeded order. Each finished
episode is appended as one JSON line to ``episodes.jsonl``; a re-run skips what is already there.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from robossm_ros.jsonl import append_jsonl, read_jsonl


@dataclass(frozen=True)
class Point:
    """One configuration to evaluate (all episodes of a point share one prefilled prompt)."""

    model: str  # label, e.g. "robossm" or "icrt"
    checkpoint: str
    suite: str
    task: str
    prompt_demos: int  # N_test
    dilation: int = 1  # time dilation alpha: each prompt frame repeated alpha times
    gamma: float = 1.0  # test-time beta-scaling
    seed: int = 0
    prompt_task: str = ""  # whose demonstrations the prompt is ("": the point's own task; prompt swap)
    prefill_gamma: float = 0.0  # beta-scaling while the prompt is folded in (0: the point's gamma; --prompt-average)

    def fields(self) -> dict:
        """The point as a dict; ``prompt_task`` and ``prefill_gamma`` only when set, so the points (and results
        files) of evaluations without a prompt swap or prompt averaging keep the keys they always had."""
        d = asdict(self)
        for name in ("prompt_task", "prefill_gamma"):
            if not d[name]:
                del d[name]
        return d

    @property
    def prompt_gamma(self) -> float:
        """The beta-scaling the prompt is folded in with."""
        return self.prefill_gamma or self.gamma

    def key(self) -> str:
        return json.dumps(self.fields(), sort_keys=True)


def _seed(*parts) -> list[int]:
    return [int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")]


def select_prompt(pool: list[Path], init_of: dict[Path, int], point: Point) -> list[Path]:
    """The N_test prompt bags of a point, drawn from ``pool`` (the task's bags) with the point's seed.

    Raises:
        ValueError: the pool holds fewer than N_test bags.
    """
    if point.prompt_demos == 0:
        return []
    if len(pool) < point.prompt_demos:
        raise ValueError(f"task {point.task!r}: {len(pool)} demonstration bags available, prompt_demos="
                         f"{point.prompt_demos} needs that many (generate more with `robossm demos generate`)")
    rng = np.random.default_rng(_seed(point.task, point.seed, "prompt"))
    idx = rng.choice(len(pool), size=point.prompt_demos, replace=False)
    return [pool[i] for i in sorted(idx)]


def select_init_states(n_init_states: int, excluded: set[int], episodes: int, point: Point) -> list[int]:
    """``episodes`` init states of the task not in ``excluded`` (the prompt pool's), seeded order.

    The order depends on (task, seed) only, so every N_test / gamma / model of one seed is evaluated
    on the same scenes.

    Raises:
        ValueError: not enough init states left.
    """
    free = [i for i in range(n_init_states) if i not in excluded]
    if len(free) < episodes:
        raise ValueError(f"task {point.task!r}: {len(free)} init states are not used by its prompt bags, "
                         f"{episodes} episodes requested")
    rng = np.random.default_rng(_seed(point.task, point.seed, "init"))
    return [free[i] for i in rng.permutation(len(free))[:episodes]]


class ResultsFile:
    """Append-only JSON-lines file of episode outcomes; the unit of resumption is an episode.

    A half-written last line (a run killed mid-write) is skipped on reading and the next record starts
    on a fresh line (see :mod:`robossm_ros.jsonl`): nothing already written is lost.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # a line cut short by an interrupted write is ignored (with a note): that episode is simply redone
        self.rows: list[dict] = [r for r in read_jsonl(self.path) if "point" in r and "episode" in r]
        self.done = {(r["point"], r["episode"]) for r in self.rows}

    def has(self, point: Point, episode: int) -> bool:
        return (point.key(), episode) in self.done

    def append(self, point: Point, episode: int, outcome: dict, extra: dict) -> None:
        row = {"point": point.key(), "episode": episode, **point.fields(), **outcome, **extra}
        append_jsonl(self.path, row)
        self.rows.append(row)
        self.done.add((point.key(), episode))
