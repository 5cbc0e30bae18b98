"""policy_node's control loop: which observation to answer, the policy step, the action published.

Between activate and deactivate the loop answers observations: in ``realtime`` a timer at
``control_rate_hz`` takes the freshest complete observation (:class:`~robossm_ros.nodes.sync.ObservationSync`),
in ``lockstep`` every complete observation triple is answered as it completes and a re-sent one gets the
cached action again. Each episode starts from a clone of the prompt's prefilled state. An observation
whose proprio does not survive the model's dtype is refused before the state is replaced
(:func:`~robossm_ros.models.finite.checked_step`), and a failing step never ends the loop: both say why
there is no action (throttled log, diagnostics).
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from sensor_msgs.msg import JointState

from robossm_ros.data.policy_io import clip_action, policy_obs
from robossm_ros.models.finite import NonFiniteError, checked_step
from robossm_ros.nodes import convert
from robossm_ros.nodes.policy_diagnostics import Diagnostics
from robossm_ros.nodes.sync import ObservationSync, TakeResult

NS = 1_000_000_000


class ControlLoop:
    """The served policy, its recurrent state and the stepping of one policy_node.

    Args:
        node: the node whose clock, logger and timers it uses.
        paused: whether control pauses now (a live recording is running).
    """

    def __init__(self, node, paused: Callable[[], bool]):
        self._node = node
        self._paused = paused
        self.policy = None
        self.prompt = None  # the PromptManager
        self.state = None  # the recurrent state of the running episode
        self.mode = "realtime"
        self.sync = ObservationSync(NS)
        self.diag = Diagnostics()
        self.active = False
        self.steps_since_reset = 0
        self._publisher = None  # the lifecycle action publisher
        self._cached: JointState | None = None  # lockstep: the last action, re-sent for a repeat
        self._timer = None  # realtime: the control timer
        self._episode_id = None  # the latest episode the sim bridge announced

    def configure(self, policy, prompt, mode: str, max_obs_age_s: float, publisher, diag: Diagnostics) -> None:
        """Serve ``policy`` with ``prompt``: inactive, the state at the prompt's."""
        self.policy, self.prompt, self.mode = policy, prompt, mode
        self.state = prompt.fresh_state()
        self.sync = ObservationSync(int(max_obs_age_s * NS), lockstep=mode == "lockstep")
        self.diag = diag
        self._publisher = publisher
        self._episode_id = None
        self.steps_since_reset = 0
        self._cached = None

    def release(self) -> None:
        """Forget the policy, prompt and state (the node frees their memory)."""
        self.stop()
        self.policy = self.prompt = self.state = self._publisher = None

    def start(self, control_rate_hz: float) -> None:
        """Activate: a new episode from the kept prompt state (no prefill again), then answer observations."""
        self.reset_episode()
        if self.mode == "realtime":
            self._timer = self._node.create_timer(1.0 / control_rate_hz, self.tick)
        self.active = True

    def stop(self) -> None:
        """No action after this returns: the callbacks run on the node's executor, one at a time."""
        self.active = False
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = None
        self._cached = None

    def set_rate(self, control_rate_hz: float) -> None:
        """A new realtime control rate, at once if the timer runs."""
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
            self._timer = self._node.create_timer(1.0 / control_rate_hz, self.tick)

    def reset_episode(self) -> None:
        """A new episode from the prompt state."""
        self.state = self.prompt.fresh_state()
        self.sync.reset()
        self._cached = None
        self.steps_since_reset = 0

    def episode_announced(self, info: dict, episode) -> None:
        """The sim bridge announced an episode: a new one resets the state (realtime)."""
        if episode == self._episode_id:
            return
        self._episode_id = episode
        # lockstep resets come through ~/reset (the bridge's policy_reset_service), ordered before
        # the episode's first observation; a topic message has no such ordering
        if self.mode == "realtime" and self.steps_since_reset > 0:
            self._node.get_logger().info(f"new episode {info['episode']} announced: resetting")
            self.reset_episode()

    # ----------------------------------------------------------------------------- answering
    def put(self, name: str, stamp: int, value) -> None:
        """One converted observation input, while active; in lockstep a completed triple is answered."""
        if not self.active:
            return  # inactive: nothing is answered
        dropped = self.sync.put(name, stamp, value)
        if dropped:  # lockstep: older than the last answered observation, so never answerable
            self.diag.counts["old"] += 1
            self.diag.problem = dropped
            self._node.get_logger().warning(dropped, throttle_duration_sec=2.0)
        if self.mode == "lockstep" and not self._paused():
            self._answer(self.sync.take(0))

    def tick(self) -> None:
        """Realtime: answer the freshest observation (the control timer's callback)."""
        if self._paused() or not self.active:
            return
        self._answer(self.sync.take(self._node.get_clock().now().nanoseconds))

    def _answer(self, r: TakeResult) -> None:
        if not self.active:
            return
        if r.kind == "new":
            self._step_and_publish(r.stamp_ns, r.values)
        elif r.kind == "repeat" and self._cached is not None:
            self._publisher.publish(self._cached)
        elif r.kind in ("missing", "stale"):
            self.diag.counts[r.kind] += 1
            self.diag.problem = r.detail
            # two call sites: rclpy throttles per call site, and a start-up "missing" must not
            # silence a later "stale"
            if r.kind == "missing":
                self._node.get_logger().warning(f"no action: {r.detail}", throttle_duration_sec=2.0)
            else:
                self._node.get_logger().warning(f"no action: {r.detail}", throttle_duration_sec=2.0)

    def _step_and_publish(self, stamp: int, values: dict) -> None:
        jp, gr = values["joint_states"]
        obs = policy_obs({"agentview": values["agentview"], "wrist": values["wrist"],
                          "joint_pos": jp, "gripper": gr})
        log = self._node.get_logger()
        t0 = time.perf_counter()
        try:
            # checked in the model's dtype before the state is replaced: a finite but huge joint value
            # (1e38, 1e300) would overflow inside the model and poison the state until ~/reset
            action, state = checked_step(self.policy, obs, self.state, gamma=self.prompt.gamma)
            msg = convert.action_to_msg(clip_action(np.asarray(action, np.float64).reshape(-1)), stamp)
        except NonFiniteError as exc:  # refuse this observation, keep the previous state
            self.diag.counts["rejected"] += 1
            self._cached = None  # a re-send of this observation must not get an older observation's action
            self.diag.problem = f"observation {stamp / NS:.3f} s rejected, state kept: {exc}"
            log.warning(self.diag.problem, throttle_duration_sec=2.0)
            return
        except Exception as exc:  # never die in the control loop; say why there is no action
            self.diag.counts["errors"] += 1
            self.diag.problem = f"policy step failed: {type(exc).__name__}: {exc}"
            log.error(self.diag.problem, throttle_duration_sec=2.0)
            return
        self.state = state
        self._publisher.publish(msg)
        self._cached = msg
        self.steps_since_reset += 1
        now = self._node.get_clock().now().nanoseconds
        self.diag.step_ms.add((time.perf_counter() - t0) * 1e3)
        self.diag.obs_to_action_ms.add((now - stamp) / 1e6)
        self.diag.rate.tick(time.monotonic_ns())
