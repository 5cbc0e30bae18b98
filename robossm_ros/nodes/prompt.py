"""The policy node's prompt: which demonstrations, and the state prefilled from them (ROS-free).

The prompt is an ordered list of demonstrations (from bags, or recorded live from the topics). Its
prefilled state is computed once and kept; every episode starts from a clone of it, so an episode
never changes the prompt. Adding demonstrations extends the kept state with only the new ones (the
recurrent state, or the Transformer's KV cache, absorbs them in order), so a live-recorded demo
costs one demo's prefill, not the whole prompt's.

Ordering rule: demonstrations are in the order they were added; bag sources in the order listed
(the bags of one directory or glob sorted by path). Replacing the bag list with one that
does not merely append to it rebuilds the prompt as: the new list's bags, then the live-recorded
demos, and prefills it from scratch; so does a change of gamma (beta-scaling applies to prefill).

Language (the `w/ lang` and MTL checkpoints): the task instruction's embedding is part of the state
from the start, so it is set before any demo (``language=``) and a change rebuilds the prompt. MTL
policies take no demonstrations at all: adding any is refused with a clear error.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from robossm_ros.data.bagio import read_episodes
from robossm_ros.data.episode import Episode


@dataclass
class PromptDemo:
    """One demonstration of the prompt and where it came from."""

    episode: Episode
    source: str  # bag path, or "live:<n>" for a recording
    live: bool


class PromptManager:
    """Keeps the prompt's demos and prefilled state for one policy.

    Args:
        policy: a loaded policy (``prefill``, ``initial_state``; see robossm_ros.models.policy).
        gamma: test-time beta-scaling used for prefill and steps.
        image_size: (H, W) the policy needs; bags of another size are an error.
    """

    def __init__(self, policy, gamma: float = 1.0, image_size: tuple[int, int] | None = None,
                 language=None):
        self.policy = policy
        self.gamma = float(gamma)
        self.image_size = image_size
        self.language = language  # (384,) instruction embedding, for policies that use language
        self.sources: list[str] = []  # the bag sources (files, dirs, globs) as given
        self.demos: list[PromptDemo] = []
        self._live_count = 0
        self.last_prefill_s = 0.0
        self._state = self._prefill([])

    # ------------------------------------------------------------------ queries
    @property
    def n_demos(self) -> int:
        return len(self.demos)

    @property
    def n_steps(self) -> int:
        return sum(len(d.episode) for d in self.demos)

    def fresh_state(self):
        """A copy of the prefilled prompt state, to start an episode from."""
        return self._state.clone()

    def describe(self) -> str:
        n_live = sum(d.live for d in self.demos)
        if not self.takes_demos:
            return "no demonstrations (an MTL policy: language only)"
        return (f"{self.n_demos} demos ({self.n_demos - n_live} from bags, {n_live} live), "
                f"{self.n_steps} steps, prefill {self.last_prefill_s:.2f} s")

    @property
    def takes_demos(self) -> bool:
        """False for MTL policies, which were trained without prompts."""
        return bool(self.policy.config.use_prompts)

    # ------------------------------------------------------------------ changes
    def set_language(self, language) -> str:
        """Set the instruction embedding (policies with language); the prompt is prefilled again."""
        self.language = language
        self._rebuild(list(self.demos))
        return self.describe()

    def set_sources(self, sources: list[str]) -> str:
        """Make the bag part of the prompt ``sources`` (paths, directories of bags, globs).

        All bags are read before anything changes: on error the prompt stays as it was.

        Returns:
            a one-line description of the new prompt.

        Raises:
            BagError: a source matches no bag, or a bag cannot be read (names the file).
        """
        sources = [str(s) for s in sources]
        if sources and not self.takes_demos:
            raise ValueError("this checkpoint is an MTL policy: it was trained without prompts and takes "
                             "no demonstrations (leave prompt_bags empty)")
        if sources[: len(self.sources)] == self.sources:  # an append: extend the kept state
            added = self._read(sources[len(self.sources):])
            self._extend(added)
            self.sources = sources
            return self.describe()
        bags = self._read(sources)
        live = [d for d in self.demos if d.live]
        self._rebuild(bags + live)
        self.sources = sources
        return self.describe()

    def add_live(self, episode: Episode) -> str:
        """Append a demonstration recorded from the topics; returns the new description."""
        if not self.takes_demos:
            raise ValueError("this checkpoint is an MTL policy: it takes no demonstrations")
        episode.validate("live recording")
        self._check_size(episode, "live recording")
        self._live_count += 1
        self._extend([PromptDemo(episode, f"live:{self._live_count}", live=True)])
        return self.describe()

    def clear(self) -> str:
        """Drop every demonstration (bags and live)."""
        self.sources = []
        self._rebuild([])
        return self.describe()

    def set_gamma(self, gamma: float) -> str:
        """Change beta-scaling; the prompt is prefilled again with it."""
        self.gamma = float(gamma)
        self._rebuild(list(self.demos))
        return self.describe()

    # ------------------------------------------------------------------ internals
    def _check_size(self, ep: Episode, where: str) -> None:
        if self.image_size is not None and ep.image_size != tuple(self.image_size):
            raise ValueError(f"{where}: images are {ep.image_size[0]}x{ep.image_size[1]}, the policy "
                             f"needs {self.image_size[0]}x{self.image_size[1]}")

    def _read(self, sources: list[str]) -> list[PromptDemo]:
        if not sources:
            return []
        out = []
        for source in sources:  # in the order given; the bags of one directory or glob sorted by path
            eps = read_episodes(source, image_size=self.image_size)
            out += [PromptDemo(e, str(p), live=False) for e, p in zip(eps, eps.paths)]
        return out

    def _prefill(self, demos: list[PromptDemo]):
        t0 = time.perf_counter()
        if demos:
            state = self.policy.prefill([d.episode for d in demos], gamma=self.gamma, language=self.language)
        else:  # no prompt (yet, or cleared; or an MTL policy): the state before any demonstration
            state = self.policy.initial_state(self.language)
        self.last_prefill_s = time.perf_counter() - t0
        return state

    def _rebuild(self, demos: list[PromptDemo]) -> None:
        self._state = self._prefill(demos)
        self.demos = demos

    def _extend(self, demos: list[PromptDemo]) -> None:
        if not demos:
            return
        t0 = time.perf_counter()
        # prefill continuing from the kept state == prefill of the whole prompt (the model is causal)
        self._state = self.policy.prefill([d.episode for d in demos], gamma=self.gamma, state=self._state)
        self.last_prefill_s = time.perf_counter() - t0
        self.demos = self.demos + demos


def instruction_from_bags(sources: list[str]) -> str:
    """The language instruction recorded in the first bag of ``sources`` (its demo_info), or ""."""
    from robossm_ros.data.bagio import find_bags, summarize_bag

    if not sources:
        return ""
    bags = find_bags(sources)
    info = summarize_bag(bags[0]).info if bags else None
    return (info.language if info is not None else "") or ""


def instruction_embedding(instruction: str, sources: list[str]):
    """(384,) embedding of ``instruction``, or of the first prompt bag's instruction if it is empty.

    Raises:
        ValueError: no instruction at all (a bag recorded elsewhere has none: set one).
    """
    from robossm_ros.models.language import embed

    text = instruction or instruction_from_bags(sources)
    if not text:
        raise ValueError("this checkpoint conditions on language: set the `instruction` parameter (the "
                         "prompt bags carry no demo_info instruction)")
    return embed([text])[0], text

