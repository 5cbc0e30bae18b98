"""policy_node's diagnostics: what it counts and times while configured, and the status it publishes.

One :class:`Diagnostics` per configure (cleanup and configure again start from zero). The inputs count
their drops and conversion times into it, the control loop its steps, latencies and refusals; every
``diagnostics_period_s`` the node publishes :meth:`Diagnostics.array`, whose message is the last
problem since the previous one (then forgotten), or "ok".
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from robossm_ros.data.episode import CAMERAS
from robossm_ros.nodes.sync import RateMeter, RollingStats

COUNTS = ("stale", "missing", "errors", "rejected", "old")
"""Control ticks without an observation to answer (stale, missing), failed policy steps (errors), refused
observations (rejected: non-finite in the model's dtype) and lockstep samples older than the last answer (old)."""
DROPPED = ("agentview", "wrist", "joint_states", "action")
"""The inputs whose malformed messages are dropped (and counted)."""


class Diagnostics:
    """Counters, latencies and the last problem of one configured policy_node."""

    def __init__(self):
        self.step_ms = RollingStats()  # policy step, observation in to action out of the model
        self.obs_to_action_ms = RollingStats()  # observation stamp to the action's publication
        self.convert_ms = {cam: RollingStats() for cam in CAMERAS}  # message to fitted image
        self.rate = RateMeter()  # actions published
        self.counts = dict.fromkeys(COUNTS, 0)
        self.dropped = dict.fromkeys(DROPPED, 0)
        self.problem = ""  # the last problem since the previous report

    def array(self, name: str, stamp, *, active: bool, mode: str, control_rate_hz: float, now_ns: int,
              prompt, episode_steps: int, recorder, model: str, checkpoint: str) -> DiagnosticArray:
        """The diagnostics message, and the last problem forgotten.

        Args:
            name: the node's name (the status is "<name>: control").
            stamp: builtin_interfaces/Time of the message.
            active: the lifecycle state is active (else inactive).
            now_ns: monotonic nanoseconds, for the achieved rate.
            prompt: the :class:`~robossm_ros.nodes.prompt.PromptManager`.
            recorder: the :class:`~robossm_ros.nodes.recorder.DemoRecorder`.
        """
        st = DiagnosticStatus(name=f"{name}: control", hardware_id=model)
        if recorder.active:
            st.level, st.message = DiagnosticStatus.OK, "recording a demonstration (control paused)"
        elif not active:
            st.level, st.message = DiagnosticStatus.OK, "inactive: no actions until activated"
            if self.problem:
                st.message += f"; {self.problem}"
        elif self.problem:
            st.level, st.message = DiagnosticStatus.WARN, self.problem
        else:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        self.problem = ""

        def ms(stats, q):
            return f"{stats.percentile(q):.2f}"

        values = {
            "lifecycle_state": "active" if active else "inactive",
            "mode": mode, "achieved_rate_hz": f"{self.rate.rate_hz(now_ns):.2f}",
            "target_rate_hz": f"{control_rate_hz:.2f}" if mode == "realtime" else "lockstep",
            "step_latency_ms_p50": ms(self.step_ms, 50), "step_latency_ms_p99": ms(self.step_ms, 99),
            "obs_to_action_ms_p50": ms(self.obs_to_action_ms, 50),
            "obs_to_action_ms_p99": ms(self.obs_to_action_ms, 99),
            "prompt_demos": str(prompt.n_demos), "prompt_steps": str(prompt.n_steps),
            "prompt_prefill_s": f"{prompt.last_prefill_s:.3f}", "gamma": f"{prompt.gamma:g}",
            "episode_steps": str(episode_steps),
            "recording": str(recorder.active), "recorded_actions": str(recorder.n_actions),
            "stale_ticks": str(self.counts["stale"]), "missing_ticks": str(self.counts["missing"]),
            "step_errors": str(self.counts["errors"]),
            "rejected_observations": str(self.counts["rejected"]), "dropped_old": str(self.counts["old"]),
            **{f"dropped_{k}": str(v) for k, v in self.dropped.items()},
            **{f"{cam}_convert_ms_{q}": ms(self.convert_ms[cam], n) for cam in CAMERAS
               for q, n in (("p50", 50), ("p99", 99))},
            "model": model, "checkpoint": checkpoint,
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = stamp
        return arr
