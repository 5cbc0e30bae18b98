"""``ros2 run robossm_ros policy_node``: a prompted RoboSSM (or ICRT) policy serving a robot.

Start-up: load the checkpoint (the model type, RoboSSM or ICRT, comes from it), warm the model up
(first-call compilation and kernels, so neither the first observation nor a prompt set at run time pays
them), read the prompt bags, prefill the prompt state once and keep it; only then "ready" and the
services. Each episode starts from a copy of that state.

Topics (relative names; remap them, don't configure them):
  in   camera/agentview/image_raw, camera/wrist/image_raw  sensor_msgs/Image rgb8   (sensor-data QoS)
  in   joint_states   sensor_msgs/JointState (contract joint names, any order)      (sensor-data QoS)
  in   action         the action topic, read only while recording a live demonstration
  in   episode        std_msgs/String JSON from the sim bridge: a new episode resets the state
                      (realtime mode; in lockstep the bridge calls ~/reset instead, see below)
  out  action         sensor_msgs/JointState, names dx..gripper, values clipped to [-1, 1],
                      header.stamp = the stamp of the observation it answers
  out  diagnostics    diagnostic_msgs/DiagnosticArray, every diagnostics_period_s

Services (std_srvs/Trigger, in the node's private namespace):
  ~/reset            start a new episode from the prompt state
  ~/start_recording  record a demonstration from the topics (control pauses meanwhile)
  ~/stop_recording   end it and fold it into the prompt state
  ~/clear_prompt     drop every demonstration (prompt_bags becomes [])
Adding demonstrations from bags is a parameter update (the standard SetParameters service):
  ros2 param set /policy_node prompt_bags "['bags/a', 'bags/more/*']"
A list that extends the current one prefills only the added bags; any other list rebuilds.

Modes:
- ``realtime``: a timer at ``control_rate_hz`` answers the latest observation if every input is
  younger than ``max_obs_age_s`` and it was not answered before; otherwise no action, and a
  throttled warning names the missing or stale input.
- ``lockstep``: answers each observation triple (identical stamps, as the sim bridge publishes them)
  exactly once, as soon as it is complete; a re-sent observation gets the cached action again.

A malformed message is logged (throttled) and dropped: the node never dies of one bad message. An
observation whose proprio does not survive the model's dtype (a finite but huge joint value: 1e38
overflows float32 after normalisation) is refused with a throttled warning before the state is
replaced, so the next valid observation is answered (diagnostics: rejected_observations). Parameter
changes are atomic (all or nothing) and a refusal names the parameter and what it expects.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robossm_ros.models.finite import NonFiniteError, checked_step
from robossm_ros.nodes import convert
from robossm_ros.nodes.convert import ConversionError
from robossm_ros.nodes.params import MODES, bag_list, request_problem, validate_parameter  # noqa: F401
from robossm_ros.nodes.prompt import PromptManager, instruction_embedding, warm_up
from robossm_ros.nodes.spin import spin_node
from robossm_ros.nodes.recorder import DemoRecorder
from robossm_ros.nodes.sync import ObservationSync, RateMeter, RollingStats

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
NS = 1_000_000_000


class PolicyNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("policy_node", **kwargs)
        self._declare_parameters()
        self.mode = self._p("mode")
        self._load()
        self.state = self.prompt.fresh_state()
        self.sync = ObservationSync(int(self._p("max_obs_age_s") * NS), lockstep=self.mode == "lockstep")
        self.recorder = DemoRecorder(self._p("record_max_steps"))
        self._episode_id = None
        self._steps_since_reset = 0
        self._cached: JointState | None = None  # lockstep: the last action, re-sent for a repeat
        self._step_ms = RollingStats()
        self._obs_to_action_ms = RollingStats()
        self._rate = RateMeter()
        self._counts = {"stale": 0, "missing": 0, "errors": 0, "rejected": 0, "old": 0}
        self._dropped = {n: 0 for n in ("agentview", "wrist", "joint_states", "action")}
        self._last_problem = ""
        self._create_interfaces()
        self.get_logger().info(f"ready ({self.mode}); prompt {self.prompt.describe()}")

    def set_parameters_atomically(self, parameter_list):
        """Refuse, with a reason naming the parameter and what it expects, what rclpy would refuse
        with "expected '3' got '4'" or "undeclared parameter(s): []"; the rest goes to rclpy (and on to
        :meth:`_on_set_parameters`). Both parameter services (and ``ros2 param set``) come through here."""
        declared = {}
        for name in self.list_parameters([], 0).names:
            d = self.describe_parameter(name)
            declared[name] = (None if d.dynamic_typing else Parameter.Type(d.type).name, bool(d.read_only))
        bad = request_problem([(p.name, p.type_.name, p.value) for p in parameter_list], declared, self.get_name())
        if bad:
            self.get_logger().warning(f"parameter change refused: {bad}")
            return SetParametersResult(successful=False, reason=bad)
        return super().set_parameters_atomically(parameter_list)

    def _declare_parameters(self) -> None:
        ro = ParameterDescriptor(read_only=True, description="fixed at start-up: restart the node to change it")
        self.declare_parameter("checkpoint", "", ro)
        self.declare_parameter("device", "cpu", ro)
        self.declare_parameter("mode", "realtime", ro)
        self.declare_parameter("torch_threads", 1, ro)
        self.declare_parameter("compile", False, ro)
        self.declare_parameter("compile_step", False, ro)
        # any type: `prompt_bags:=[]` arrives untyped (or as a byte array), and an unset list is no prompt
        self.declare_parameter("prompt_bags", [], ParameterDescriptor(
            dynamic_typing=True, description="bag files, directories of bags or globs (a list of strings)"))
        self.declare_parameter("control_rate_hz", convert.wire_contract().control_rate_hz)
        self.declare_parameter("gamma", 1.0)
        self.declare_parameter("instruction", "", ParameterDescriptor(
            description="task instruction for language-conditioned checkpoints (w/ lang, MTL); "
                        "empty: the first prompt bag's"))
        self.declare_parameter("max_obs_age_s", 0.5)
        self.declare_parameter("record_max_steps", 5000)
        self.declare_parameter("diagnostics_period_s", 1.0)
        for name in ("checkpoint", "device", "mode", "torch_threads", "control_rate_hz", "gamma", "max_obs_age_s",
                     "record_max_steps", "diagnostics_period_s", "prompt_bags"):
            bad = validate_parameter(name, self.get_parameter(name).value)
            if bad:
                raise ValueError(bad)

    def _load(self) -> None:
        """Load the checkpoint, read the prompt bags and prefill (once)."""
        import torch

        from robossm_ros.models.checkpoint import load_policy

        log = self.get_logger()
        if self._p("torch_threads") > 0:
            # a batch-1 control step is too small to gain from intra-op threads, and on a loaded
            # machine their hand-offs dominate its latency (measured: p90 15 ms at 1 thread, 108 ms
            # at 2, on a busy 2-core host)
            torch.set_num_threads(self._p("torch_threads"))
        t0 = time.perf_counter()
        self.policy = load_policy(self._p("checkpoint"), device=self._p("device"))
        if self._p("compile"):
            # torch.compile the whole-sequence (prefill) scan: 5-40 s on first use, faster long prompts
            self.policy.set_runtime(compile=True)
        if self._p("compile_step"):
            # torch.compile the control step (encoder, and RoboSSM's Longhorn step): compiled here, before
            # the services appear, so the first real observation is answered at full speed
            self.policy.set_runtime(compile_step=True)
        # before ready: a fresh process's first prefill and step pay compilation / kernel set-up (the
        # first 32-demo prefill took ~9x a warm one), which a prompt set at run time must not
        log.info(warm_up(self.policy))
        self.image_hw = _policy_image_hw(self.policy)  # messages of another size are dropped
        sources = bag_list(self._p("prompt_bags"))
        language = None
        if self.policy.config.use_language:
            language, text = instruction_embedding(self._p("instruction"), sources)
            log.info(f"language instruction: {text!r}")
        self.prompt = PromptManager(self.policy, self._p("gamma"), self.image_hw, language=language)
        log.info(f"loaded {_model_name(self.policy)} from {self._p('checkpoint')} in {time.perf_counter() - t0:.2f} s")
        if not self.prompt.takes_demos:
            if sources:
                log.warning("an MTL checkpoint takes no demonstrations: prompt_bags are not prefilled "
                            "(only their instruction is used, when `instruction` is empty)")
        elif sources:
            log.info(f"prompt: {self.prompt.set_sources(sources)}")
        else:
            log.warning("prompt_bags is empty: the policy runs without demonstrations until some are added")
        self._clearing = False
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _create_interfaces(self) -> None:
        c = convert.wire_contract()
        self._topic = {"agentview": c.agentview_topic, "wrist": c.wrist_topic,
                       "joint_states": c.joint_states_topic, "action": c.action_topic}
        self._pub_action = self.create_publisher(JointState, c.action_topic, 10)
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        for cam in ("agentview", "wrist"):
            self.create_subscription(Image, self._topic[cam], lambda m, n=cam: self._on_image(n, m),
                                     qos_profile_sensor_data)
        self.create_subscription(JointState, c.joint_states_topic, self._on_joints, qos_profile_sensor_data)
        self.create_subscription(JointState, c.action_topic, self._on_action, qos_profile_sensor_data)
        self.create_subscription(String, "episode", self._on_episode, LATCHED)
        self._control_timer = None
        if self.mode == "realtime":
            self._control_timer = self.create_timer(1.0 / self._p("control_rate_hz"), self._control_tick)
        self._diag_timer = self.create_timer(self._p("diagnostics_period_s"), self._publish_diagnostics)
        # services last: their presence means "loaded and prefilled" to whoever waits for them
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_service(Trigger, "~/start_recording", self._srv_start_recording)
        self.create_service(Trigger, "~/stop_recording", self._srv_stop_recording)
        self.create_service(Trigger, "~/clear_prompt", self._srv_clear_prompt)

    def _p(self, name):
        return self.get_parameter(name).value

    # ----------------------------------------------------------------------------- parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Apply a (possibly multi-parameter) change atomically: every prompt change (bags, gamma,
        instruction) is computed in one :meth:`PromptManager.update` that leaves the prompt untouched
        on error, and the timers / recorder change only once that succeeded."""
        new = {p.name: p.value for p in params}
        for name, value in new.items():
            bad = validate_parameter(name, value)
            if bad:
                return SetParametersResult(successful=False, reason=bad)
        change = {}
        try:
            if "prompt_bags" in new:
                if self._clearing:
                    change["clear"] = True
                else:
                    change["sources"] = bag_list(new["prompt_bags"])
            if "gamma" in new and new["gamma"] != self.prompt.gamma:
                change["gamma"] = new["gamma"]
            if "instruction" in new and self.policy.config.use_language:
                bags = change.get("sources", bag_list(self._p("prompt_bags")))
                change["language"], text = instruction_embedding(new["instruction"], bags)
            if change:
                msg = self.prompt.update(**change)
                if "language" in change:
                    msg = f"instruction {text!r}: {msg}"
                self._prompt_changed(msg)
        except Exception as exc:  # a bad bag, an empty instruction: refused, the prompt stays as it was
            names = ", ".join(n for n in ("prompt_bags", "gamma", "instruction") if n in new)
            reason = f"{names}: {type(exc).__name__}: {exc} (nothing was changed)"
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        if "max_obs_age_s" in new:
            self.sync.max_age_ns = int(new["max_obs_age_s"] * NS)
        if "control_rate_hz" in new and self._control_timer is not None:
            self.destroy_timer(self._control_timer)
            self._control_timer = self.create_timer(1.0 / new["control_rate_hz"], self._control_tick)
        if "diagnostics_period_s" in new:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(new["diagnostics_period_s"], self._publish_diagnostics)
        if "record_max_steps" in new:
            self.recorder.max_steps = int(new["record_max_steps"])  # the cap of this and later recordings
        return SetParametersResult(successful=True)

    def _prompt_changed(self, description: str) -> None:
        # The running episode continues from the new prompt: a state prefilled from the old one
        # would silently ignore what the operator just added.
        self.get_logger().info(f"prompt: {description}")
        self._reset_episode()

    # ----------------------------------------------------------------------------- inputs
    def _drop(self, name: str, exc: Exception) -> None:
        self._dropped[name] += 1
        self.get_logger().warning(f"dropping malformed message: {exc}", throttle_duration_sec=2.0)

    def _on_image(self, name: str, msg: Image) -> None:
        try:
            img = convert.image_to_array(msg, self._topic[name], expect_hw=self.image_hw)
        except ConversionError as exc:
            return self._drop(name, exc)
        self._put(name, convert.stamp_to_ns(msg.header.stamp), img)

    def _on_joints(self, msg: JointState) -> None:
        try:
            value = convert.joint_state_to_arrays(msg, self._topic["joint_states"])
        except ConversionError as exc:
            return self._drop("joint_states", exc)
        self._put("joint_states", convert.stamp_to_ns(msg.header.stamp), value)

    def _on_action(self, msg: JointState) -> None:
        if not self.recorder.active:
            return  # our own actions, or someone else's: only a recording needs them
        try:
            action = convert.msg_to_action(msg, self._topic["action"])
        except ConversionError as exc:
            return self._drop("action", exc)
        self.recorder.put_action(convert.stamp_to_ns(msg.header.stamp), action)

    def _put(self, name: str, stamp: int, value) -> None:
        self.recorder.put_obs(name, stamp, value)
        dropped = self.sync.put(name, stamp, value)
        if dropped:  # lockstep: older than the last answered observation, so never answerable
            self._counts["old"] += 1
            self._last_problem = dropped
            self.get_logger().warning(dropped, throttle_duration_sec=2.0)
        if self.mode == "lockstep" and not self.recorder.active:
            self._answer(self.sync.take(0))

    def _on_episode(self, msg: String) -> None:
        try:
            info = json.loads(msg.data)
            episode = (info["episode"], info.get("first_stamp_ns"))
        except (ValueError, KeyError, TypeError) as exc:
            self.get_logger().warning(f"episode: expected JSON with an 'episode' field, got {msg.data!r} "
                                      f"({exc})", throttle_duration_sec=5.0)
            return
        if episode == self._episode_id:
            return
        self._episode_id = episode
        # lockstep resets come through ~/reset (the bridge's policy_reset_service), ordered before
        # the episode's first observation; a topic message has no such ordering
        if self.mode == "realtime" and self._steps_since_reset > 0:
            self.get_logger().info(f"new episode {info['episode']} announced: resetting")
            self._reset_episode()

    # ----------------------------------------------------------------------------- control
    def _control_tick(self) -> None:
        if self.recorder.active:
            return
        self._answer(self.sync.take(self.get_clock().now().nanoseconds))

    def _answer(self, r) -> None:
        if r.kind == "new":
            self._step_and_publish(r.stamp_ns, r.values)
        elif r.kind == "repeat" and self._cached is not None:
            self._pub_action.publish(self._cached)
        elif r.kind in ("missing", "stale"):
            self._counts[r.kind] += 1
            self._last_problem = r.detail
            # two call sites: rclpy throttles per call site, and a start-up "missing" must not
            # silence a later "stale"
            if r.kind == "missing":
                self.get_logger().warning(f"no action: {r.detail}", throttle_duration_sec=2.0)
            else:
                self.get_logger().warning(f"no action: {r.detail}", throttle_duration_sec=2.0)

    def _step_and_publish(self, stamp: int, values: dict) -> None:
        from robossm_ros.eval.rollout import clip_action, policy_obs

        jp, gr = values["joint_states"]
        obs = policy_obs({"agentview": values["agentview"], "wrist": values["wrist"],
                          "joint_pos": jp, "gripper": gr})
        t0 = time.perf_counter()
        try:
            # checked in the model's dtype before the state is replaced: a finite but huge joint value
            # (1e38, 1e300) used to overflow inside the model and poison the state until ~/reset
            action, state = checked_step(self.policy, obs, self.state, gamma=self.prompt.gamma)
            msg = convert.action_to_msg(clip_action(np.asarray(action, np.float64).reshape(-1)), stamp)
        except NonFiniteError as exc:  # refuse this observation, keep the previous state
            self._counts["rejected"] += 1
            self._cached = None  # a re-send of this observation must not get an older observation's action
            self._last_problem = f"observation {stamp / NS:.3f} s rejected, state kept: {exc}"
            self.get_logger().warning(self._last_problem, throttle_duration_sec=2.0)
            return
        except Exception as exc:  # never die in the control loop; say why there is no action
            self._counts["errors"] += 1
            self._last_problem = f"policy step failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(self._last_problem, throttle_duration_sec=2.0)
            return
        self.state = state
        self._pub_action.publish(msg)
        self._cached = msg
        self._steps_since_reset += 1
        now = self.get_clock().now().nanoseconds
        self._step_ms.add((time.perf_counter() - t0) * 1e3)
        self._obs_to_action_ms.add((now - stamp) / 1e6)
        self._rate.tick(time.monotonic_ns())

    def _reset_episode(self) -> None:
        self.state = self.prompt.fresh_state()
        self.sync.reset()
        self._cached = None
        self._steps_since_reset = 0

    # ----------------------------------------------------------------------------- services
    def _srv_reset(self, request, response):
        self._reset_episode()
        response.success, response.message = True, f"episode reset; prompt {self.prompt.describe()}"
        return response

    def _srv_start_recording(self, request, response):
        self.recorder.start()
        response.success = True
        response.message = "recording: play a demo bag or teleoperate now, then call ~/stop_recording"
        self.get_logger().info(response.message)
        return response

    def _srv_stop_recording(self, request, response):
        if not self.recorder.active:
            response.success, response.message = False, "not recording (call ~/start_recording first)"
            return response
        try:
            ep = self.recorder.stop()
            msg = self.prompt.add_live(ep)
        except ValueError as exc:
            response.success, response.message = False, f"recording discarded: {exc}"
            self.get_logger().error(response.message)
            self._reset_episode()
            return response
        self._prompt_changed(msg)
        response.success, response.message = True, f"added a live demo of {len(ep)} steps; prompt {msg}"
        return response

    def _srv_clear_prompt(self, request, response):
        self._clearing = True
        try:
            res = self.set_parameters([Parameter("prompt_bags", Parameter.Type.STRING_ARRAY, [])])[0]
        finally:
            self._clearing = False
        response.success = bool(res.successful)
        response.message = f"prompt {self.prompt.describe()}" if res.successful else res.reason
        return response

    # ----------------------------------------------------------------------------- diagnostics
    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        st = DiagnosticStatus(name=f"{self.get_name()}: control", hardware_id=_model_name(self.policy))
        if self.recorder.active:
            st.level, st.message = DiagnosticStatus.OK, "recording a demonstration (control paused)"
        elif self._last_problem:
            st.level, st.message = DiagnosticStatus.WARN, self._last_problem
        else:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        self._last_problem = ""

        def ms(stats, q):
            return f"{stats.percentile(q):.2f}"

        values = {
            "mode": self.mode, "achieved_rate_hz": f"{self._rate.rate_hz(now):.2f}",
            "target_rate_hz": f"{self._p('control_rate_hz'):.2f}" if self.mode == "realtime" else "lockstep",
            "step_latency_ms_p50": ms(self._step_ms, 50), "step_latency_ms_p99": ms(self._step_ms, 99),
            "obs_to_action_ms_p50": ms(self._obs_to_action_ms, 50),
            "obs_to_action_ms_p99": ms(self._obs_to_action_ms, 99),
            "prompt_demos": str(self.prompt.n_demos), "prompt_steps": str(self.prompt.n_steps),
            "prompt_prefill_s": f"{self.prompt.last_prefill_s:.3f}", "gamma": f"{self.prompt.gamma:g}",
            "episode_steps": str(self._steps_since_reset),
            "recording": str(self.recorder.active), "recorded_actions": str(self.recorder.n_actions),
            "stale_ticks": str(self._counts["stale"]), "missing_ticks": str(self._counts["missing"]),
            "step_errors": str(self._counts["errors"]),
            "rejected_observations": str(self._counts["rejected"]), "dropped_old": str(self._counts["old"]),
            **{f"dropped_{k}": str(v) for k, v in self._dropped.items()},
            "model": _model_name(self.policy), "checkpoint": str(self._p("checkpoint")),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)


def _model_name(policy) -> str:
    return str(getattr(policy, "name", None) or getattr(policy, "model_type", type(policy).__name__))


def _policy_image_hw(policy) -> tuple[int, int]:
    size = int(policy.config.encoder.image_size)
    return size, size


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run robossm_ros policy_node``."""
    return spin_node(PolicyNode, "policy_node", args, startup_errors=(ValueError, FileNotFoundError))


if __name__ == "__main__":
    sys.exit(main())
