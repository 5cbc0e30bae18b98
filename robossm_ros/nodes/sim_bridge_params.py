"""sim_bridge_node's parameters (ROS-free): its :class:`~robossm_ros.nodes.params.ParamSpec` table, the check
of each value, and the camera resolution ``image_size`` 0 stands for.

Every parameter but ``autostart`` and the per-tick ones (``resend_s``, ``auto_advance``) is read when an
episode starts, so a change takes effect at the next episode.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

from robossm_ros.data.contract import load_contract
from robossm_ros.data.episode import IMAGE_SIZE, IMAGE_SIZE_RANGE, check_image_size
from robossm_ros.data.policy_io import MODES
from robossm_ros.nodes.params import INT64_MAX, UNBOUNDED, ParamSpec, one_of, raised
from robossm_ros.sim.render_detail import RENDER_DETAIL, RENDER_DETAILS, check_render_detail
from robossm_ros.sim.suites import DEFAULT_SUITE

POSITIVE_S = (0.0, UNBOUNDED)  # seconds or Hz: > 0 (the check refuses 0 itself)
COUNT = (0, INT64_MAX)


@lru_cache(maxsize=1)
def parameters() -> tuple[ParamSpec, ...]:
    """Every parameter of sim_bridge_node, in the order ``--help`` lists them."""
    lo, hi = IMAGE_SIZE_RANGE
    return (
        ParamSpec("suite", DEFAULT_SUITE, "episode", "task suite (suites.yaml) or LIBERO benchmark name"),
        ParamSpec("task", "", "episode", "LIBERO task name; '' = the suite's first test task"),
        ParamSpec("init_state", 0, "episode", "LIBERO init state of the next episode", bounds=COUNT),
        ParamSpec("max_steps", 0, "episode", "episode limit; 0 = the suite's", bounds=COUNT),
        ParamSpec("image_size", 0, "episode", f"camera resolution (square), in [{lo}, {hi}]; 0 = the checkpoint's "
                  f"(encoder.image_size), or {IMAGE_SIZE} without one", bounds=(0, hi)),
        ParamSpec("checkpoint", "", "episode",
                  "the served policy's checkpoint, read for its image size only (image_size 0); '' = none"),
        ParamSpec("seed", 0, "episode", "simulator reset seed", bounds=COUNT),
        ParamSpec("render_detail", RENDER_DETAIL, "episode", f"what the cameras draw: {' or '.join(RENDER_DETAILS)} "
                  "(visual meshes reduced, same physics; README Rendering)"),
        ParamSpec("mode", "realtime", "episode",
                  "realtime (step at control_rate_hz) or lockstep (one step per answering action)"),
        ParamSpec("control_rate_hz", float(load_contract().control_rate_hz), "episode",
                  "realtime step rate, > 0 Hz (default: the wire contract's)", bounds=POSITIVE_S),
        ParamSpec("resend_s", 1.0, "run", "lockstep: re-publish the observation if nothing answered it within "
                  "this (s, > 0)", bounds=POSITIVE_S),
        ParamSpec("autostart", True, "start", "begin an episode at start-up"),
        ParamSpec("auto_advance", False, "run", "begin the next episode (init_state + 1) when one ends"),
        ParamSpec("policy_reset_service", "", "episode", "std_srvs/Trigger called before each episode's first "
                  "observation (e.g. /policy_node/reset); '' = none"),
        ParamSpec("policy_reset_timeout_s", 30.0, "episode", "how long to wait for that service to be offered "
                  "and to answer (s, > 0; then the episode starts without it)", bounds=POSITIVE_S),
    )


def validate_parameter(name: str, value: Any) -> str | None:
    """Why ``value`` is not acceptable for sim_bridge_node's parameter ``name`` (None if it is)."""
    if name == "mode":
        return one_of(name, value, MODES)
    if name == "render_detail":
        return raised(check_render_detail, value)
    if name in ("control_rate_hz", "resend_s", "policy_reset_timeout_s") and not (
            isinstance(value, (int, float)) and value > 0):
        return f"{name} must be > 0, got {value!r}"
    if name == "image_size" and value != 0:
        return raised(check_image_size, value, "{} (or 0: the checkpoint's)")
    if name == "checkpoint" and not isinstance(value, str):
        return f"checkpoint must be a string (a checkpoint directory, or '' for none), got {value!r}"
    if name in ("init_state", "max_steps", "seed") and not (isinstance(value, int) and value >= 0):
        return f"{name} must be an int >= 0 (max_steps 0 = the suite's limit), got {value!r}"
    if name == "suite" and not value:
        return "suite must not be empty"
    return None


def image_size_for(image_size: int, checkpoint: str) -> int:
    """The camera resolution to render: ``image_size``, or when it is 0 the checkpoint's (its
    ``encoder.image_size``), or :data:`~robossm_ros.data.episode.IMAGE_SIZE` without a checkpoint.

    Raises:
        CheckpointError (a ValueError): the checkpoint cannot be read.
    """
    if image_size:
        return check_image_size(image_size)
    if not checkpoint:
        return IMAGE_SIZE
    # deferred: torch (robossm_ros.models imports it): only a bridge told a checkpoint pays for loading it
    from robossm_ros.models.checkpoint import checkpoint_image_size

    return checkpoint_image_size(checkpoint)
