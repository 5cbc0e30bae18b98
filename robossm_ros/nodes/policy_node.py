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

import torch
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from robossm_ros.nodes import convert
from robossm_ros.nodes.params import parameter_usage, parameters
from robossm_ros.nodes.policy_control import ControlLoop
from robossm_ros.nodes.policy_diagnostics import Diagnostics
from robossm_ros.nodes.policy_inputs import PolicyInputs
from robossm_ros.nodes.policy_parameters import PolicyParameters
from robossm_ros.nodes.recorder import DemoRecorder
from robossm_ros.nodes.serving import load_served, model_name, policy_image_hw
from robossm_ros.nodes.spin import spin_node

DESTROY = {"sub": "destroy_subscription", "pub": "destroy_publisher", "lpub": "destroy_lifecycle_publisher",
           "timer": "destroy_timer", "srv": "destroy_service"}


class PolicyNode(LifecycleNode):
    """See the module docstring. Its parameters are :class:`PolicyParameters`, its subscriptions
    :class:`PolicyInputs`, its control loop :class:`ControlLoop` and its diagnostics :class:`Diagnostics`;
    the node holds the lifecycle, the publishers and the services."""

    def __init__(self, **kwargs):
        super().__init__("policy_node", **kwargs)
        self.params = PolicyParameters(self)  # declares them
        self.configured = False
        self.finished = False  # shutdown reached: spin_node ends the process
        self.configure_error = ""
        self.recorder = DemoRecorder(5000)
        self.diag = Diagnostics()
        self.control = ControlLoop(self, paused=lambda: self.recorder.active)
        self.inputs = PolicyInputs(self)
        self._handles: list = []  # (kind, handle) created by configure, destroyed by cleanup
        self._action_sub = None  # the action topic's subscription, held while recording
        self._pub_diag = None
        self._diag_timer = None
        self.add_on_set_parameters_callback(self.params.on_set)
        self.get_logger().info("unconfigured (call ~/change_state configure, then activate: "
                               "`ros2 lifecycle set <node> configure`)" if not self.params("autostart") else
                               "starting: configure, then activate (autostart)")

    def set_parameters_atomically(self, parameter_list):
        """Both parameter services (and ``ros2 param set``) come through here: a request
        :meth:`PolicyParameters.refusal` refuses never reaches rclpy."""
        refused = self.params.refusal(parameter_list)
        return refused if refused is not None else super().set_parameters_atomically(parameter_list)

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
        self.get_logger().info(f"ready ({self.control.mode}): configured in {time.perf_counter() - t0:.2f} s, "
                               f"inactive (no action until activated); prompt {self.control.prompt.describe()}; "
                               f"cameras {self.inputs.summary()}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self.control.start(self.params("control_rate_hz"))
        ret = super().on_activate(state)  # enables the action publisher
        self.get_logger().info(f"active ({self.control.mode}): answering observations with actions; prompt "
                               f"{self.control.prompt.describe()}")
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.control.stop()
        ret = super().on_deactivate(state)
        self.get_logger().info("inactive: no further actions; the prompt state is kept (activate resumes from it)")
        return ret

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("unconfigured: model, prompt and topics freed")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._release()
        self.finished = True
        self.get_logger().info(f"finalized (from {state.label}): exiting")
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().error(f"error in a transition from {state.label}: everything freed, unconfigured")
        return TransitionCallbackReturn.SUCCESS

    def _configure(self) -> None:
        p = self.params
        p.check_all()
        self.inputs.read_joint_names()
        policy, prompt = load_served(p, self.get_logger())
        self.inputs.fit_cameras(policy_image_hw(policy))
        self.recorder = DemoRecorder(p("record_max_steps"))
        self.diag = Diagnostics()
        publisher = self._create_interfaces()
        self.control.configure(policy, prompt, p("mode"), p("max_obs_age_s"), publisher, self.diag)
        self.configured = True

    def _release(self) -> None:
        """Destroy what configure created and free the model (cleanup, shutdown, error, a failed configure)."""
        self.configured = False
        self.control.release()
        for kind, h in reversed(self._handles):
            try:
                getattr(self, DESTROY[kind])(h)
            except Exception:  # noqa: BLE001 - freeing must go on
                pass
        self._handles.clear()
        self._pub_diag = self._diag_timer = self._action_sub = None
        gc.collect()
        if str(self.params("device")).startswith("cuda"):
            torch.cuda.empty_cache()

    def _create_interfaces(self):
        """The topics, the diagnostics timer and the services; returns the action publisher."""
        keep = self._handles.append
        # a lifecycle publisher: it publishes only while active (and the node steps only while active)
        action = self.create_lifecycle_publisher(JointState, convert.wire_contract().action_topic, 10)
        keep(("lpub", action))
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        keep(("pub", self._pub_diag))
        self._handles += [("sub", sub) for sub in self.inputs.subscribe()]
        self._diag_timer = self.create_timer(self.params("diagnostics_period_s"), self._publish_diagnostics)
        keep(("timer", self._diag_timer))
        # services last: their presence means "loaded and prefilled" to whoever waits for them
        for name, cb in (("~/reset", self._srv_reset), ("~/start_recording", self._srv_start_recording),
                         ("~/stop_recording", self._srv_stop_recording), ("~/clear_prompt", self._srv_clear_prompt)):
            keep(("srv", self.create_service(Trigger, name, cb)))
        return action

    # ----------------------------------------------------------------------------- what parameter changes call
    def prompt_changed(self, description: str) -> None:
        """The running episode continues from the new prompt: a state prefilled from the old one would
        silently ignore what the operator just added."""
        self.get_logger().info(f"prompt: {description}")
        self.control.reset_episode()

    def set_diagnostics_period(self, period_s: float) -> None:
        old = self._diag_timer
        self._diag_timer = self.create_timer(period_s, self._publish_diagnostics)
        self._handles = [("timer", self._diag_timer) if h is old else (k, h) for k, h in self._handles]
        self.destroy_timer(old)

    # ----------------------------------------------------------------------------- services
    def _srv_reset(self, request, response):
        self.control.reset_episode()
        response.success, response.message = True, f"episode reset; prompt {self.control.prompt.describe()}"
        return response

    def _srv_start_recording(self, request, response):
        if self._action_sub is None:  # actions are read only while recording (PolicyInputs.listen_to_actions)
            self._action_sub = self.inputs.listen_to_actions()
            self._handles.append(("sub", self._action_sub))
        self.recorder.start()
        response.success = True
        response.message = "recording: play a demo bag or teleoperate now, then call ~/stop_recording"
        self.get_logger().info(response.message)
        return response

    def _srv_stop_recording(self, request, response):
        if not self.recorder.active:
            response.success, response.message = False, "not recording (call ~/start_recording first)"
            return response
        self._stop_listening_to_actions()
        try:
            ep = self.recorder.stop()
            msg = self.control.prompt.add_live(ep)
        except ValueError as exc:
            response.success, response.message = False, f"recording discarded: {exc}"
            self.get_logger().error(response.message)
            self.control.reset_episode()
            return response
        self.prompt_changed(msg)
        response.success, response.message = True, f"added a live demo of {len(ep)} steps; prompt {msg}"
        return response

    def _stop_listening_to_actions(self) -> None:
        sub, self._action_sub = self._action_sub, None
        if sub is not None:
            self._handles = [(k, h) for k, h in self._handles if h is not sub]
            self.destroy_subscription(sub)

    def _srv_clear_prompt(self, request, response):
        res = self.params.clear_prompt()
        response.success = bool(res.successful)
        response.message = f"prompt {self.control.prompt.describe()}" if res.successful else res.reason
        return response

    # ----------------------------------------------------------------------------- diagnostics
    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        c = self.control
        self._pub_diag.publish(self.diag.array(
            self.get_name(), self.get_clock().now().to_msg(), active=c.active, mode=c.mode,
            control_rate_hz=self.params("control_rate_hz"), now_ns=now, prompt=c.prompt,
            episode_steps=c.steps_since_reset, recorder=self.recorder, model=model_name(c.policy),
            checkpoint=str(self.params("checkpoint"))))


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
            "-r camera/wrist/image_raw:=/hand/image_raw\n\n" + doc + "\n\n"
            + parameter_usage("policy_node", parameters()) + "\n")


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run robossm_ros policy_node``."""
    return spin_node(make_node, "policy_node", args, startup_errors=(ValueError, FileNotFoundError),
                     usage=usage, parameter_types={p.name: p.type_name for p in parameters()})


if __name__ == "__main__":
    sys.exit(main())
