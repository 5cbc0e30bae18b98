"""What an episode of a policy starts from: its task instruction and its prompt demonstrations.

One rule for every evaluation (in process, over ROS, offline) and for the policy node: a policy with
language (the `w/ lang` and MTL variants) is conditioned on its task instruction's embedding, the others
ignore the instruction; a prompted policy folds its demonstrations into the state, in order, and an MTL
policy takes none (its prompt is ignored).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robossm_ros.data.episode import Episode
from robossm_ros.models.language import embed
from robossm_ros.models.policy import PolicyState, SequencePolicy


def task_language(policy: SequencePolicy, instruction: str) -> np.ndarray | None:
    """The (384,) embedding of ``instruction`` for a policy with language; None for one without.

    Raises:
        ValueError: an empty instruction for a policy with language.
    """
    if not policy.config.use_language:
        return None
    return embed([instruction])[0]


def serving_gamma(policy: SequencePolicy, gamma: float) -> float:
    """The beta-scaling to serve ``policy`` at: ``gamma``, or for 0 the checkpoint's own (``test_gamma``, from its
    ``extra.test_gamma``; 1 where it records none). policy_node's ``gamma`` and ``eval --over-ros --gamma``
    default to 0."""
    return float(gamma) if gamma else float(policy.test_gamma)


def averaged_prefill_gamma(gamma: float, prompt_demos: int, train_prompt_demos: int) -> float:
    """The beta-scaling that folds ``prompt_demos`` demonstrations in as the training prompt's worth of them
    (prompt averaging): ``gamma * min(1, train_prompt_demos / prompt_demos)``.

    Most of a Longhorn state's elements decay by less than half over a demonstration, so over a prompt they
    add up: a trained RoboSSM's state norm grows with every demo (layer 0: 10 after 2 demos, 27 after 16), out
    of the range it was trained on. Scaling the prefill's beta by N_train / N_test writes each demo 1/N_test as
    strongly, so the slow part of the state holds an average over all the demos at about the trained size,
    while the control steps keep their own gamma (the fast part, the current motion, is unchanged).
    """
    if prompt_demos <= train_prompt_demos or prompt_demos <= 0 or train_prompt_demos <= 0:
        return float(gamma)
    return float(gamma) * train_prompt_demos / prompt_demos


def prompt_state(policy: SequencePolicy, prompt: Sequence[Episode], language: np.ndarray | None = None,
                 gamma: float = 1.0, time_dilation: int = 1) -> PolicyState:
    """The state an episode of ``policy`` starts from.

    Args:
        policy: a loaded policy.
        prompt: demonstrations, folded in in this order; ignored by an MTL policy. None at all: the state
            before any demonstration (a prompt not given yet).
        language: the task instruction's embedding (:func:`task_language`) for a policy with language.
        gamma: beta-scaling while folding the prompt in (``SequencePolicy.prefill``).
        time_dilation: repeat every prompt frame this many times (paper Fig. 6); 1 = off.

    Raises:
        ValueError: a malformed demonstration, a missing language embedding (both naming what).
    """
    demos = list(prompt) if policy.config.use_prompts else []
    if not demos:
        return policy.initial_state(language)
    return policy.prefill(demos, gamma=gamma, time_dilation=time_dilation, language=language)
