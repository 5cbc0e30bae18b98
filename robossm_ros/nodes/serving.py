"""What policy_node's configure loads (ROS-free): the checkpoint, set up and warmed up, and its prompt.

:func:`load_served` reads the parameters through a getter, so it serves the node and a test alike.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from robossm_ros.models.checkpoint import load_policy
from robossm_ros.models.conditioning import serving_gamma
from robossm_ros.nodes.params import bag_list
from robossm_ros.nodes.prompt import PromptManager, instruction_embedding, warm_up


def model_name(policy) -> str:
    """The served model's name, as the diagnostics report it."""
    return str(getattr(policy, "name", None) or getattr(policy, "model_type", type(policy).__name__))


def policy_image_hw(policy) -> tuple[int, int]:
    """(H, W) of the images ``policy`` takes: its checkpoint's image size (no parameter sets it)."""
    size = int(policy.config.encoder.image_size)
    return size, size


def load_served(p: Callable[[str], Any], log) -> tuple[Any, PromptManager]:
    """Load the checkpoint, read the prompt bags and prefill (once).

    Args:
        p: parameter name -> its value (policy_node's parameters).
        log: a logger with ``info`` and ``warning``.

    Returns:
        (policy, prompt).
    """
    if p("torch_threads") > 0:
        # a batch-1 control step is too small to gain from intra-op threads, and on a loaded
        # machine their hand-offs dominate its latency
        torch.set_num_threads(p("torch_threads"))
    t0 = time.perf_counter()
    policy = load_policy(p("checkpoint"), device=p("device"))
    if p("compile"):
        # torch.compile the whole-sequence (prefill) scan: 5-40 s on first use, faster long prompts
        policy.set_runtime(compile=True)
    if p("compile_step"):
        # torch.compile the control step (encoder, and RoboSSM's Longhorn step): compiled here, before
        # the services appear, so the first real observation is answered at full speed
        policy.set_runtime(compile_step=True)
    # before ready: a fresh process's first prefill and step pay compilation / kernel set-up (several
    # times a warm one), which a prompt set at run time must not
    log.info(warm_up(policy))
    sources = bag_list(p("prompt_bags"))
    language = None
    if policy.config.use_language:
        language, text = instruction_embedding(p("instruction"), sources)
        log.info(f"language instruction: {text!r}")
    prompt = PromptManager(policy, serving_gamma(policy, p("gamma")), policy_image_hw(policy), language=language)
    log.info(f"loaded {model_name(policy)} from {p('checkpoint')} in {time.perf_counter() - t0:.2f} s")
    if not prompt.takes_demos:
        if sources:
            log.warning("an MTL checkpoint takes no demonstrations: prompt_bags are not prefilled "
                        "(only their instruction is used, when `instruction` is empty)")
    elif sources:
        log.info(f"prompt: {prompt.set_sources(sources)}")
    else:
        log.warning("prompt_bags is empty: the policy runs without demonstrations until some are added")
    return policy, prompt
