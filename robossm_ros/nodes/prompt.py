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
Every change is atomic (:meth:`PromptManager.update`): all bags are read and checked, and the new state
is prefilled and checked finite, before anything changes; on any error the prompt stays as it was.
A demonstration whose proprio does not survive the policy's normalisation in its dtype (a finite but
huge joint value) is refused naming its bag: it would poison the kept state for good.

A prompt holds at most :data:`~robossm_ros.nodes.params.MAX_PROMPT_DEMOS` demonstrations (bags and live
recordings; a bag listed twice counts twice), counted from the bag paths before any bag is read.

Language (the `w/ lang` and MTL checkpoints): the task instruction's embedding is part of the state
from the start, so it is set before any demo (``language=``) and a change rebuilds the prompt. MTL
policies take no demonstrations at all: adding any is refused with a clear error.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from robossm_ros.data.bag_discovery import find_bags
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.episode import Episode
from robossm_ros.models.conditioning import prompt_state
from robossm_ros.models.finite import proprio_problem, state_problem
from robossm_ros.models.language import embed
from robossm_ros.nodes.params import MAX_PROMPT_DEMOS

_KEEP = object()  # "leave this as it is" (None is a valid language: no language)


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
    def update(self, sources: list[str] | None = None, gamma: float | None = None, language=_KEEP,
               clear: bool = False) -> str:
        """Change any of the bag sources, gamma and the language embedding at once, atomically.

        Every bag is read and checked and the new state prefilled (and checked finite) before anything
        changes: on any error the prompt (sources, demos, gamma, language, state) stays exactly as it was.

        Args:
            sources: the new bag list (see :meth:`set_sources`); None keeps it.
            gamma: the new beta-scaling; None keeps it.
            language: the new instruction embedding (policies with language); omitted keeps it.
            clear: drop every demonstration, bags and live ones (``sources`` is then ignored).

        Returns:
            a one-line description of the new prompt.

        Raises:
            BagError: a source matches no bag, or a bag cannot be read (names the file);
            ValueError: demos for an MTL policy, more than MAX_PROMPT_DEMOS demos, a bag whose values do not
                survive the model's dtype.
        """
        new_gamma = self.gamma if gamma is None else float(gamma)
        new_language = self.language if language is _KEEP else language
        rebuild = new_gamma != self.gamma or language is not _KEEP
        new_sources, added = self.sources, []
        demos = list(self.demos)
        if clear:
            new_sources, demos, rebuild = [], [], True
        elif sources is not None:
            new_sources = [str(s) for s in sources]
            if new_sources and not self.takes_demos:
                raise ValueError("this checkpoint is an MTL policy: it was trained without prompts and takes "
                                 "no demonstrations (leave prompt_bags empty)")
            if not rebuild and new_sources[: len(self.sources)] == self.sources:  # an append: extend the state
                added = self._read(new_sources[len(self.sources):], keep=len(demos))
            else:
                live = [d for d in demos if d.live]
                demos = self._read(new_sources, keep=len(live)) + live
                rebuild = True
        t0 = time.perf_counter()
        if rebuild:
            state = self._prefill(demos, new_gamma, new_language)
        elif added:
            # prefill continuing from the kept state == prefill of the whole prompt (the model is causal)
            state = self.policy.prefill([d.episode for d in added], gamma=self.gamma, state=self._state)
            demos = demos + added
        else:
            state = self._state
        self._check_state(state, since=0 if rebuild else self._state.steps,
                          what=[d.source for d in (demos if rebuild else added)])
        prefill_s = time.perf_counter() - t0 if (rebuild or added) else self.last_prefill_s
        # commit: nothing above changed self
        self.sources, self.demos, self.gamma, self.language = new_sources, demos, new_gamma, new_language
        self._state, self.last_prefill_s = state, prefill_s
        return self.describe()

    def set_language(self, language) -> str:
        """Set the instruction embedding (policies with language); the prompt is prefilled again."""
        return self.update(language=language)

    def set_sources(self, sources: list[str]) -> str:
        """Make the bag part of the prompt ``sources`` (paths, directories of bags, globs).

        All bags are read before anything changes: on error the prompt stays as it was.

        Returns:
            a one-line description of the new prompt.

        Raises:
            BagError: a source matches no bag, or a bag cannot be read (names the file).
        """
        return self.update(sources=sources)

    def add_live(self, episode: Episode) -> str:
        """Append a demonstration recorded from the topics; returns the new description."""
        if not self.takes_demos:
            raise ValueError("this checkpoint is an MTL policy: it takes no demonstrations")
        if self.n_demos >= MAX_PROMPT_DEMOS:
            raise ValueError(f"the prompt already holds {self.n_demos} demonstrations, the most it may "
                             f"(MAX_PROMPT_DEMOS); clear it or set fewer prompt_bags first")
        episode.validate("live recording")
        self._check_size(episode, "live recording")
        self._check_values(episode, "live recording")
        demo = PromptDemo(episode, f"live:{self._live_count + 1}", live=True)
        t0 = time.perf_counter()
        state = self.policy.prefill([episode], gamma=self.gamma, state=self._state)
        self._check_state(state, since=self._state.steps, what=[demo.source])
        self._live_count += 1
        self._state, self.demos, self.last_prefill_s = state, self.demos + [demo], time.perf_counter() - t0
        return self.describe()

    def clear(self) -> str:
        """Drop every demonstration (bags and live)."""
        return self.update(clear=True)

    def set_gamma(self, gamma: float) -> str:
        """Change beta-scaling; the prompt is prefilled again with it."""
        return self.update(gamma=gamma)

    # ------------------------------------------------------------------ internals
    def _check_size(self, ep: Episode, where: str) -> None:
        if self.image_size is not None and ep.image_size != tuple(self.image_size):
            raise ValueError(f"{where}: images are {ep.image_size[0]}x{ep.image_size[1]}, the policy "
                             f"needs {self.image_size[0]}x{self.image_size[1]}")

    def _check_values(self, ep: Episode, where: str) -> None:
        """Every proprio value must survive the policy's normalisation in its dtype (a 1e38 joint in a
        prompt bag would poison the prompt state for good)."""
        problem = proprio_problem(self.policy, ep.proprio)
        if problem:
            raise ValueError(f"{where}: {problem}")

    def _check_state(self, state, since: int, what: list[str]) -> None:
        problem = state_problem(state, since=since)
        if problem:
            raise ValueError(f"prompt of {what}: {problem} after prefill (a value in these demos overflows "
                             f"inside the model); the prompt is unchanged")

    def _read(self, sources: list[str], keep: int = 0) -> list[PromptDemo]:
        """The demos of ``sources``, read and checked; ``keep`` demos stay beside them, so at most
        MAX_PROMPT_DEMOS - ``keep`` bags may be listed (counted before any is read)."""
        # in the order given; the bags of one directory or glob sorted by path
        bags = [bag for source in sources for bag in find_bags(source)]
        if keep + len(bags) > MAX_PROMPT_DEMOS:
            kept = f" besides the {keep} the prompt keeps" if keep else ""
            raise ValueError(f"prompt_bags: {len(bags)} demonstrations{kept}; a prompt holds at most "
                             f"{MAX_PROMPT_DEMOS} (MAX_PROMPT_DEMOS; a bag listed twice counts twice)")
        out = []
        for bag in bags:
            e = read_episode(bag, image_size=self.image_size)
            self._check_values(e, str(bag))
            out.append(PromptDemo(e, str(bag), live=False))
        return out

    def _prefill(self, demos: list[PromptDemo], gamma: float | None = None, language=_KEEP):
        gamma = self.gamma if gamma is None else gamma
        language = self.language if language is _KEEP else language
        # no demos (yet, cleared, or MTL): the state before any demonstration
        return prompt_state(self.policy, [d.episode for d in demos], language, gamma=gamma)


def instruction_from_bags(sources: list[str]) -> str:
    """The language instruction recorded in the first bag of ``sources`` (its demo_info), or ""."""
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
    text = instruction or instruction_from_bags(sources)
    if not text:
        raise ValueError("this checkpoint conditions on language: set the `instruction` parameter (the "
                         "prompt bags carry no demo_info instruction)")
    return embed([text])[0], text


def warm_up(policy) -> str:
    """Pay every first-call cost of ``policy`` before a node reports ready (see ``SequencePolicy.warm_up``)."""
    return policy.warm_up()
