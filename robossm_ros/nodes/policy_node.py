"""``ros2 run robossm_ros policy_node``: a prompted RoboSSM (or ICRT) policy serving a robot.

A managed (lifecycle) node, as nav2 and the ros2/demos lifecycle examples are: it moves nothing until it
is activated. The standard services ~/change_state and ~/get_state (``ros2 lifecycle set /policy_node
configure``) walk it through:
  unconfigured -configure->  inactive: checkpoint loaded and warmed up (first-call compilation and
                             kernels), prompt bags read and prefilled once, topics and services up;
                             no action is published
  inactive     -activate->   active: each episode starts from a copy of the kept prompt state and
                             observations are answered with actions
  active       -deactivate-> inactive: no further action message, at once; the prompt state is kept,
                             so the next activate resumes from it without prefilling again
  inactive     -cleanup->    unconfigured: model, prompt and topics freed
  any          -shutdown->   finalized: the process exits (code 0)
A failed configure (bad checkpoint, bad bag, bags of another image size, a bad parameter, an unmapped
joint) logs one line "configure failed: <reason>" and leaves the node unconfigured; the parameters read
by configure can be changed while unconfigured. ``autostart`` (default true) runs configure and
activate at start-up, so ``ros2 run`` stays one command; a failed configure then ends the process with
exit code 2 and the reason on stderr.

Topics (relative names; remap them, don't configure them):
  in   camera/agentview/image_raw, camera/wrist/image_raw  sensor_msgs/Image rgb8, bgr8, rgba8 or bgra8,
       any size; or with <camera>.transport compressed, camera/<camera>/image_raw/compressed
       sensor_msgs/CompressedImage JPEG or PNG (what image_transport republishes)  (sensor-data QoS).
       Each frame is centre-cropped to the checkpoint's aspect ratio (or <camera>.crop_box) and
       resized to its image size (<camera>.interpolation, default area); see robossm_ros.nodes.camera.
       <camera>.reliability reliable subscribes reliably: with Fast DDS's default transports a best-effort
       frame larger than its 512 KB shared-memory segment (raw 640x480 and up) is lost between processes.
  in   joint_states   sensor_msgs/JointState: the joints named by proprio_joint_names (default the
                      checkpoint's own), in any order; other joints are ignored  (sensor-data QoS)
  in   action         the action topic, read only while recording a live demonstration
  in   episode        std_msgs/String JSON from the sim bridge: a new episode resets the state
                      (realtime mode; in lockstep the bridge calls ~/reset instead, see below)
  out  action         sensor_msgs/JointState, names dx..gripper, values clipped to [-1, 1],
                      header.stamp = the stamp of the observation it answers (active only)
  out  diagnostics    diagnostic_msgs/DiagnosticArray, every diagnostics_period_s (inactive and
                      active): lifecycle state, rates, latencies, per-camera conversion time, drops

Services (std_srvs/Trigger, in the node's private namespace, while configured):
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

A malformed message is logged (throttled) and dropped: the node never dies of one bad message; an
image encoding it does not decode gets its own throttled warning naming the encoding. An observation
whose proprio does not survive the model's dtype (a finite but huge joint value: 1e38 overflows float32
after normalisation) is refused with a throttled warning before the state is replaced, so the next valid
observation is answered (diagnostics: rejected_observations). Parameter changes are atomic (all or
nothing) and a refusal names the parameter and what it expects.
"""
from __future__ import annotations

import gc
import sys
import time
import traceback

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robossm_ros.data.episode import CAMERAS
from robossm_ros.data.policy_io import clip_action, policy_obs
from robossm_ros.models.checkpoint import load_policy
from robossm_ros.models.finite import NonFiniteError, checked_step
from robossm_ros.nodes import convert
from robossm_ros.nodes.camera import CameraFit, check_crop_box
from robossm_ros.nodes.convert import ConversionError, UnsupportedEncodingError
from robossm_ros.nodes.params import (bag_list, parameter_usage, parameters, request_problem,
                                      validate_parameter)
from robossm_ros.nodes.prompt import PromptManager, instruction_embedding, warm_up
from robossm_ros.nodes.recorder import DemoRecorder
from robossm_ros.nodes.spin import spin_node, warn_undeclared_overrides
from robossm_ros.nodes.sync import ObservationSync, RateMeter, RollingStats

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_CAMERA = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
"""<camera>.reliability reliable: the newest frames only (keep last 2), but none lost in transit."""
NS = 1_000_000_000


class PolicyNode(LifecycleNode):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("policy_node", **kwargs)
        self._declare_parameters()
        self.policy = None
        self.prompt = None
        self.state = None
        self.mode = self._p("mode")
        self._configured = False
        self._active = False
        self.finished = False  # shutdown reached: spin_node ends the process
        self.configure_error = ""
        self._clearing = False
        self._handles: list = []  # (kind, handle) created by configure, destroyed by cleanup
        self._pub_action = None
        self._control_timer = None
        self._diag_timer = None
        self.recorder = DemoRecorder(5000)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info("unconfigured (call ~/change_state configure, then activate: "
                               "`ros2 lifecycle set <node> configure`)" if not self._p("autostart") else
                               "starting: configure, then activate (autostart)")

    # ----------------------------------------------------------------------------- lifecycle
    def on_configure(self, state) -> TransitionCallbackReturn:
        """Load the checkpoint, prefill the prompt, create the topics and services; nothing is published
        as an action until activate. On any error: one line "configure failed: <reason>", everything
        half-made is freed and the node stays unconfigured."""
        t0 = time.perf_counter()
        try:
            self._configure()
        except Exception as exc:  # noqa: BLE001 - a bad checkpoint, bag, parameter: refused in one line
            self.get_logger().debug(traceback.format_exc())
            self._release()
            self.configure_error = _one_line(exc)
            self.get_logger().error(f"configure failed: {self.configure_error} (the node stays unconfigured: "
                                    f"fix the parameter and configure again)")
            return TransitionCallbackReturn.FAILURE
        self.configure_error = ""
        self.get_logger().info(f"ready ({self.mode}): configured in {time.perf_counter() - t0:.2f} s, inactive (no "
                               f"action until activated); prompt {self.prompt.describe()}; cameras "
                               f"{self._camera_summary()}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._reset_episode()  # an episode starts from the kept prompt state (no prefill again)
        if self.mode == "realtime":
            self._control_timer = self.create_timer(1.0 / self._p("control_rate_hz"), self._control_tick)
        self._active = True
        ret = super().on_activate(state)  # enables the action publisher
        self.get_logger().info(f"active ({self.mode}): answering observations with actions; prompt "
                               f"{self.prompt.describe()}")
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_control()
        ret = super().on_deactivate(state)
        self.get_logger().info("inactive: no further actions; the prompt state is kept (activate resumes from it)")
        return ret

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("unconfigured: model, prompt and topics freed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._stop_control()
        self._release()
        self.finished = True
        self.get_logger().info(f"finalized (from {state.label}): exiting")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self._stop_control()
        self._release()
        self.get_logger().error(f"error in a transition from {state.label}: everything freed, unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def _stop_control(self) -> None:
        """No action after this returns: the callbacks run on this executor, one at a time."""
        self._active = False
        if self._control_timer is not None:
            self.destroy_timer(self._control_timer)
            self._control_timer = None
        self._cached = None

    def _configure(self) -> None:
        self._check_parameters()
        self.mode = self._p("mode")
        self._joint_names = convert.proprio_joint_names(self._p("proprio_joint_names"))
        self._load()
        self._fits = {}
        for cam in CAMERAS:
            box = check_crop_box(self._p(f"{cam}.crop_box"))
            fit = CameraFit(self.image_hw, box, self._p(f"{cam}.interpolation"))
            if box is not None and box[2] * self.image_hw[0] != box[3] * self.image_hw[1]:
                self.get_logger().warning(
                    f"{cam}.crop_box {list(box)} is {box[2]}x{box[3]}, not the checkpoint's aspect ratio "
                    f"({self.image_hw[1]}x{self.image_hw[0]}): {cam} images are stretched")
            self._fits[cam] = fit
        self.state = self.prompt.fresh_state()
        self.sync = ObservationSync(int(self._p("max_obs_age_s") * NS), lockstep=self.mode == "lockstep")
        self.recorder = DemoRecorder(self._p("record_max_steps"))
        self._episode_id = None
        self._steps_since_reset = 0
        self._cached: JointState | None = None  # lockstep: the last action, re-sent for a repeat
        self._step_ms = RollingStats()
        self._obs_to_action_ms = RollingStats()
        self._convert_ms = {cam: RollingStats() for cam in CAMERAS}
        self._rate = RateMeter()
        self._counts = {"stale": 0, "missing": 0, "errors": 0, "rejected": 0, "old": 0}
        self._dropped = {n: 0 for n in ("agentview", "wrist", "joint_states", "action")}
        self._last_problem = ""
        self._create_interfaces()
        self._configured = True

    def _release(self) -> None:
        """Destroy what configure created and free the model (cleanup, shutdown, a failed configure)."""
        self._configured = False
        for kind, h in reversed(self._handles):
            try:
                {"sub": self.destroy_subscription, "pub": self.destroy_publisher, "timer": self.destroy_timer,
                 "srv": self.destroy_service, "lpub": self.destroy_lifecycle_publisher}[kind](h)
            except Exception:  # noqa: BLE001 - freeing must go on
                pass
        self._handles.clear()
        self._pub_action = self._diag_timer = None
        device = str(self._p("device"))
        self.policy = self.prompt = self.state = None
        gc.collect()
        if device.startswith("cuda"):
            torch.cuda.empty_cache()

    def _check_parameters(self) -> None:
        """Every value configure reads, checked first (a ValueError naming the parameter)."""
        for spec in parameters():
            bad = validate_parameter(spec.name, self._p(spec.name))
            if bad:
                raise ValueError(bad)

    def _camera_summary(self) -> str:
        parts = []
        for cam in CAMERAS:
            box = self._fits[cam].crop_box
            parts.append(f"{cam} {self._p(f'{cam}.transport')} {self._p(f'{cam}.reliability')} -> "
                         f"{self.image_hw[1]}x{self.image_hw[0]} "
                         f"({'centre crop' if box is None else 'crop ' + str(list(box))}, "
                         f"{self._fits[cam].interpolation})")
        return ", ".join(parts)

    # ----------------------------------------------------------------------------- parameters
    def set_parameters_atomically(self, parameter_list):
        """Refuse, with a reason naming the parameter and what it expects, what rclpy would refuse
        with "expected '3' got '4'" or "undeclared parameter(s): []", and a parameter that configure
        reads while the node is configured; the rest goes to rclpy (and on to
        :meth:`_on_set_parameters`). Both parameter services (and ``ros2 param set``) come through here."""
        when = {p.name: p.when for p in parameters()}
        state = "active" if self._active else "inactive"
        declared = {}
        for name in self.list_parameters([], 0).names:
            d = self.describe_parameter(name)
            ro = bool(d.read_only)
            if not ro and self._configured and when.get(name) == "configure":
                ro = (f"read by configure; {self.get_name()} is {state}: deactivate and cleanup, set it, "
                      f"configure again")
            declared[name] = (None if d.dynamic_typing else Parameter.Type(d.type).name, ro)
        bad = request_problem([(p.name, p.type_.name, p.value) for p in parameter_list], declared, self.get_name())
        if bad:
            self.get_logger().warning(f"parameter change refused: {bad}")
            return SetParametersResult(successful=False, reason=bad)
        return super().set_parameters_atomically(parameter_list)

    def _declare_parameters(self) -> None:
        for spec in parameters():
            desc = ParameterDescriptor(
                description=spec.description, dynamic_typing=spec.dynamic_typing,
                read_only=spec.when == "start",
                additional_constraints={"start": "fixed at start-up", "configure":
                                        "read by configure: settable while unconfigured",
                                        "run": "settable at any time"}[spec.when])
            # any type for prompt_bags: `prompt_bags:=[]` arrives untyped (or as a byte array)
            self.declare_parameter(spec.name, spec.default, desc)
        warn_undeclared_overrides(self)

    def _load(self) -> None:
        """Load the checkpoint, read the prompt bags and prefill (once)."""
        log = self.get_logger()
        if self._p("torch_threads") > 0:
            # a batch-1 control step is too small to gain from intra-op threads, and on a loaded
            # machine their hand-offs dominate its latency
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
        # before ready: a fresh process's first prefill and step pay compilation / kernel set-up (several
        # times a warm one), which a prompt set at run time must not
        log.info(warm_up(self.policy))
        self.image_hw = _policy_image_hw(self.policy)  # every camera frame is fitted to this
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

    def _create_interfaces(self) -> None:
        c = convert.wire_contract()
        self._topic = {"agentview": c.agentview_topic, "wrist": c.wrist_topic,
                       "joint_states": c.joint_states_topic, "action": c.action_topic}
        keep = self._handles.append
        # a lifecycle publisher: it publishes only while active (and the node steps only while active)
        self._pub_action = self.create_lifecycle_publisher(JointState, c.action_topic, 10)
        keep(("lpub", self._pub_action))
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        keep(("pub", self._pub_diag))
        for cam in CAMERAS:
            if self._p(f"{cam}.transport") == "compressed":
                self._topic[cam] += "/compressed"  # image_transport's name for the compressed stream
                msg_type = CompressedImage
            else:
                msg_type = Image
            qos = qos_profile_sensor_data if self._p(f"{cam}.reliability") == "best_effort" else RELIABLE_CAMERA
            keep(("sub", self.create_subscription(msg_type, self._topic[cam], lambda m, n=cam: self._on_image(n, m),
                                                  qos)))
        keep(("sub", self.create_subscription(JointState, c.joint_states_topic, self._on_joints,
                                              qos_profile_sensor_data)))
        keep(("sub", self.create_subscription(JointState, c.action_topic, self._on_action, qos_profile_sensor_data)))
        keep(("sub", self.create_subscription(String, "episode", self._on_episode, LATCHED)))
        self._diag_timer = self.create_timer(self._p("diagnostics_period_s"), self._publish_diagnostics)
        keep(("timer", self._diag_timer))
        # services last: their presence means "loaded and prefilled" to whoever waits for them
        for name, cb in (("~/reset", self._srv_reset), ("~/start_recording", self._srv_start_recording),
                         ("~/stop_recording", self._srv_stop_recording), ("~/clear_prompt", self._srv_clear_prompt)):
            keep(("srv", self.create_service(Trigger, name, cb)))

    def _p(self, name):
        return self.get_parameter(name).value

    # ----------------------------------------------------------------------------- parameter changes
    def _on_set_parameters(self, params) -> SetParametersResult:
        """Apply a (possibly multi-parameter) change atomically: every prompt change (bags, gamma,
        instruction) is computed in one :meth:`PromptManager.update` that leaves the prompt untouched
        on error, and the timers / recorder change only once that succeeded."""
        new = {p.name: p.value for p in params}
        for name, value in new.items():
            bad = validate_parameter(name, value)
            if bad:
                return SetParametersResult(successful=False, reason=bad)
        if not self._configured:  # nothing loaded yet: configure reads the values
            return SetParametersResult(successful=True)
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
            old = self._diag_timer
            self._diag_timer = self.create_timer(new["diagnostics_period_s"], self._publish_diagnostics)
            self._handles = [("timer", self._diag_timer) if h is old else (k, h) for k, h in self._handles]
            self.destroy_timer(old)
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
        if name in self.sync.inputs:  # "no action" (log and diagnostics) then says why the input is absent
            self.sync.dropped(name, str(exc))
        if isinstance(exc, UnsupportedEncodingError):  # its own call site: never hidden by other drops
            self._last_problem = f"cannot use this camera: {exc}"
            self.get_logger().warning(f"cannot use this camera: {exc}", throttle_duration_sec=5.0)
        else:
            self.get_logger().warning(f"dropping malformed message: {exc}", throttle_duration_sec=2.0)

    def _on_image(self, name: str, msg: Image | CompressedImage) -> None:
        t0 = time.perf_counter()
        try:
            img = convert.camera_msg_to_array(msg, self._topic[name], self._fits[name])
        except ConversionError as exc:
            return self._drop(name, exc)
        self._convert_ms[name].add((time.perf_counter() - t0) * 1e3)
        self._put(name, convert.stamp_to_ns(msg.header.stamp), img)

    def _on_joints(self, msg: JointState) -> None:
        try:
            value = convert.joint_state_to_arrays(msg, self._topic["joint_states"], self._joint_names)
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
        if not self._active:
            return  # inactive: nothing is answered (a recording still sees the observation)
        dropped = self.sync.put(name, stamp, value)
        if dropped:  # lockstep: older than the last answered observation, so never answerable
            self._counts["old"] += 1
            self._last_problem = dropped
            self.get_logger().warning(dropped, throttle_duration_sec=2.0)
        if self.mode == "lockstep" and not self.recorder.active:
            self._answer(self.sync.take(0))

    def _on_episode(self, msg: String) -> None:
        try:
            info, episode = convert.parse_episode_announcement(msg.data)
        except ValueError as exc:
            self.get_logger().warning(f"episode: {exc}", throttle_duration_sec=5.0)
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
        if self.recorder.active or not self._active:
            return
        self._answer(self.sync.take(self.get_clock().now().nanoseconds))

    def _answer(self, r) -> None:
        if not self._active:
            return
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
        elif not self._active:
            st.level, st.message = DiagnosticStatus.OK, "inactive: no actions until activated"
            if self._last_problem:
                st.message += f"; {self._last_problem}"
        elif self._last_problem:
            st.level, st.message = DiagnosticStatus.WARN, self._last_problem
        else:
            st.level, st.message = DiagnosticStatus.OK, "ok"
        self._last_problem = ""

        def ms(stats, q):
            return f"{stats.percentile(q):.2f}"

        values = {
            "lifecycle_state": "active" if self._active else "inactive",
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
            **{f"{cam}_convert_ms_{q}": ms(self._convert_ms[cam], n) for cam in CAMERAS
               for q, n in (("p50", 50), ("p99", 99))},
            "model": _model_name(self.policy), "checkpoint": str(self._p("checkpoint")),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)


def _model_name(policy) -> str:
    return str(getattr(policy, "name", None) or getattr(policy, "model_type", type(policy).__name__))


def _policy_image_hw(policy) -> tuple[int, int]:
    """(H, W) of the images ``policy`` takes: its checkpoint's image size (no parameter sets it)."""
    size = int(policy.config.encoder.image_size)
    return size, size


def _one_line(exc: BaseException) -> str:
    """An exception as the one line a configure failure logs (our errors already name file and field)."""
    text = " ".join(str(exc).split("\n")).strip()
    return text if isinstance(exc, (ValueError, FileNotFoundError)) and text else f"{type(exc).__name__}: {text}"


class StartupError(ValueError):
    """autostart: configure (or activate) failed; the message is the reason."""


def make_node() -> PolicyNode:
    """The node, walked through configure and activate when ``autostart`` is true.

    Raises:
        StartupError: autostart and configure failed (the node is destroyed first).
    """
    node = PolicyNode()
    if not node.get_parameter("autostart").value:
        return node
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        reason = node.configure_error or "configure failed (see the log above)"
        node.destroy_node()
        raise StartupError(reason)
    if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
        node.destroy_node()
        raise StartupError("activate failed (see the log above)")
    return node


def usage() -> str:
    """``policy_node --help``."""
    doc = (__doc__ or "").strip()
    return ("usage: policy_node [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r FROM:=TO] ...]\n"
            "  e.g. ros2 run robossm_ros policy_node --ros-args --params-file config/policy_node.yaml "
            "-r camera/wrist/image_raw:=/hand/image_raw\n\n" + doc + "\n\n" + parameter_usage("policy_node") + "\n")


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run robossm_ros policy_node``."""
    return spin_node(make_node, "policy_node", args, startup_errors=(ValueError, FileNotFoundError),
                     usage=usage, parameter_types={p.name: p.type_name for p in parameters()})


if __name__ == "__main__":
    sys.exit(main())
