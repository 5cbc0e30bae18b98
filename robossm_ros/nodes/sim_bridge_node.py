"""``ros2 run robossm_ros sim_bridge_node``: a LIBERO task as a stand-in robot.

Publishes (relative names, remappable):
  camera/agentview/image_raw, camera/wrist/image_raw  sensor_msgs/Image rgb8 (sensor-data QoS)
  joint_states                                      sensor_msgs/JointState, contract joint names
  episode           std_msgs/String, JSON, latched: an episode started
                    {"event": "start", "episode", "suite", "task", "language", "init_state",
                     "max_steps", "mode", "first_stamp_ns"}
  episode_outcome   std_msgs/String, JSON, reliable + transient-local (depth 20): an episode ended
                    {"episode", "suite", "task", "init_state", "success", "score", "steps",
                     "max_steps", "reason", "wall_s", "actions_sha256", "held_steps"}
                    (held_steps: realtime steps taken without a fresh action)
  diagnostics       diagnostic_msgs/DiagnosticArray, 1 Hz
Subscribes:
  action            sensor_msgs/JointState (names dx..gripper), header.stamp = observation answered;
                    values are clipped to [-1, 1] before stepping, as the in-process evaluator does
                    (robossm_ros.data.policy_io.clip_action); a non-finite action is dropped
Cameras: square, ``image_size`` pixels per side; 0 (the default) = the size of the checkpoint the
``checkpoint`` parameter names (what the policy it serves takes), or
``robossm_ros.data.episode.IMAGE_SIZE`` when it names none.
Services:
  ~/reset           std_srvs/Trigger: (re)start an episode from the current parameters
  ~/next_episode    std_srvs/Trigger: init_state += 1 (wrapping), then start it

Why JSON in std_msgs/String for episode records: any ROS 2 installation can publish, echo and parse
it without a rosidl build, and fields can be added without breaking subscribers.

Timing modes (parameter ``mode``):
- ``lockstep``: the simulator advances exactly one step per action whose header stamp equals the
  stamp of the observation it last published; other actions are ignored. If nothing answers within
  ``resend_s`` the same observation (same stamp) is published again, so a lost best-effort message
  cannot stall an evaluation. Deterministic: the outcome depends only on the policy's answers.
- ``realtime``: the simulator steps at ``control_rate_hz`` whether or not an action came; without an
  action received since the previous step, the arm holds still (zero motion, gripper as last
  commanded). On a small CPU rendering two cameras can take longer than a control period, so the
  achieved rate is lower; diagnostics report it.

Episodes: ``autostart`` begins one at start-up; ``auto_advance`` begins the next (init_state + 1)
when one ends; otherwise call a service. With ``policy_reset_service`` (e.g. "/policy_node/reset")
the bridge calls that std_srvs/Trigger and publishes the episode's first observation only after it
answered: the policy then starts every episode from a fresh prompt state, in order, which is what
makes lockstep evaluation deterministic across episodes. Parameters
(:mod:`robossm_ros.nodes.sim_bridge_params`) take effect at the next episode, but for resend_s and
auto_advance (at once) and autostart (read-only).
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robossm_ros.nodes import convert
from robossm_ros.nodes.convert import ConversionError
from robossm_ros.nodes.declare import declare_parameters, first_problem, request_refusal
from robossm_ros.nodes.params import parameter_usage
from robossm_ros.nodes.sim_bridge_params import image_size_for, parameters, validate_parameter
from robossm_ros.nodes.spin import spin_node
from robossm_ros.nodes.sync import RateMeter, RollingStats
from robossm_ros.sim import suites
from robossm_ros.sim.episode_runner import EpisodeRunner
from robossm_ros.sim.libero_env import LiberoEnv  # LIBERO itself loads when the first env is built

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
OUTCOMES = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def usage() -> str:
    """``sim_bridge_node --help``."""
    return ("usage: sim_bridge_node [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r FROM:=TO] ...]\n\n"
            + (__doc__ or "").strip() + "\n\n" + parameter_usage("sim_bridge_node", parameters()) + "\n")


class SimBridgeNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs):
        super().__init__("sim_bridge_node", **kwargs)
        declare_parameters(self, parameters(), validate_parameter, prefix="sim_bridge_node: bad parameter: ")
        bad = first_problem(self, parameters(), validate_parameter)
        if bad:
            raise ValueError(f"sim_bridge_node: bad parameter: {bad}")
        self.add_on_set_parameters_callback(self._on_set_parameters)

        c = convert.wire_contract()
        self._pub_img = {
            "agentview": self.create_publisher(Image, c.agentview_topic, qos_profile_sensor_data),
            "wrist": self.create_publisher(Image, c.wrist_topic, qos_profile_sensor_data),
        }
        self._pub_joints = self.create_publisher(JointState, c.joint_states_topic, qos_profile_sensor_data)
        self._pub_episode = self.create_publisher(String, "episode", LATCHED)
        self._pub_outcome = self.create_publisher(String, "episode_outcome", OUTCOMES)
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self.create_subscription(JointState, c.action_topic, self._on_action, qos_profile_sensor_data)

        self._env = None
        self._env_key = None
        self._episodes_started = 0
        self._reset_clients: dict[str, object] = {}
        self._runner: EpisodeRunner | None = None
        self._waiting_stamp: int | None = None  # lockstep: stamp of the observation awaiting an action
        self._last_msgs: list = []  # the last observation's messages, for re-sending
        self._last_pub = 0.0
        self._last_stamp = 0
        self._latest_action: np.ndarray | None = None  # realtime: newest action since the last step
        self._hold_gripper = -1.0
        self._held = 0  # realtime: steps of this episode without a fresh action
        self._resends = 0
        self._bad_actions = 0
        self._step_s = RollingStats()
        self._rate = RateMeter()
        self._mode = self.get_parameter("mode").value
        self._rt_timer = None
        self.create_timer(0.1, self._resend_tick)
        self.create_timer(1.0, self._publish_diagnostics)
        self._ensure_env()  # build the simulator now: the services below mean "ready"
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_service(Trigger, "~/next_episode", self._srv_next)
        if self.get_parameter("autostart").value:
            self._start_episode()

    # ----------------------------------------------------------------------------- parameters
    def set_parameters_atomically(self, parameter_list):
        """Refuse, with a reason naming the parameter and what it expects, a request rclpy would refuse
        with a bare one (a type, a range); the rest goes to rclpy. The parameter services come through here."""
        bad = request_refusal(self, parameter_list, validate_parameter)
        if bad:
            return SetParametersResult(successful=False, reason=bad)
        return super().set_parameters_atomically(parameter_list)

    def _on_set_parameters(self, params) -> SetParametersResult:
        bad = next((r for p in params if (r := validate_parameter(p.name, p.value))), None)
        return SetParametersResult(successful=bad is None, reason=bad or "")

    def _param(self, name):
        return self.get_parameter(name).value

    # ----------------------------------------------------------------------------- episodes
    def _ensure_env(self):
        suite, task = self._param("suite"), self._param("task")
        if not task:
            task = suites.get_suite(suite).test_tasks[0]
        max_steps = self._param("max_steps") or None
        size = image_size_for(self._param("image_size"), self._param("checkpoint"))
        key = (suite, task, size, self._param("seed"), max_steps, self._param("render_detail"))
        if self._env is None or key != self._env_key:
            if self._env is not None:
                self._env.close()
            self.get_logger().info(f"building LIBERO env {suite}/{task} ({key[2]} px, render detail {key[5]})")
            self._env = LiberoEnv(suite, task, image_size=key[2], cameras=True, seed=key[3], max_steps=max_steps,
                                  render_detail=key[5])
            self._env_key = key
            self._runner = EpisodeRunner(self._env, suite)
        return self._env

    def _start_episode(self) -> str:
        """Reset the simulator to the ``init_state`` parameter and begin an episode; returns a description.

        With ``policy_reset_service`` set, the first observation is published only after that
        service (the policy's ``~/reset``) has answered, so the policy starts the episode from a
        fresh prompt state: what makes lockstep runs deterministic across episodes.
        """
        if self._runner is not None and self._runner.active:
            self._publish_outcome(self._runner.outcome(reason="reset"))
        self._stop_timer()
        self._waiting_stamp = None
        env = self._ensure_env()
        self._mode = self._param("mode")
        obs = self._runner.start(self._param("init_state"))
        self._runner.episode = self._episodes_started  # counts across env rebuilds
        self._episodes_started += 1
        self._latest_action = None
        self._hold_gripper = -1.0
        self._held = 0
        token = self._runner.episode
        desc = f"episode {token}: {env.task_name} from init state {self._runner.init_state}"
        service = self._param("policy_reset_service")
        if not service:
            self._begin_episode(obs, token)
            return desc
        client = self._reset_clients.get(service)
        if client is None:
            client = self._reset_clients[service] = self.create_client(Trigger, service)
        timeout_s = self._param("policy_reset_timeout_s")
        deadline = time.monotonic() + timeout_s
        state = {"asked": False, "begun": False}  # a stopped policy may never answer: the deadline covers both

        def begin():
            if not state["begun"] and token == self._runner.episode:
                state["begun"] = True
                self._begin_episode(obs, token)

        def poll():
            if token != self._runner.episode or state["begun"]:  # superseded by a newer reset, or answered
                self.destroy_timer(timer)
                return
            if not state["asked"] and client.service_is_ready():
                state["asked"] = True
                client.call_async(Trigger.Request()).add_done_callback(lambda fut: answered(fut))
            elif time.monotonic() > deadline:
                self.destroy_timer(timer)
                self.get_logger().error(f"policy reset service {service!r} "
                                        f"{'did not answer within' if state['asked'] else 'not available after'} "
                                        f"{timeout_s} s: starting without it")
                begin()

        def answered(fut):
            res = fut.result()
            if res is None or not res.success:
                self.get_logger().error(f"policy reset service {service!r} failed: "
                                        f"{getattr(res, 'message', fut.exception())}")
            begin()

        timer = self.create_timer(0.02, poll)
        return desc + f" (after {service} answers)"

    def _begin_episode(self, obs: dict, token: int) -> None:
        env = self._env
        stamp = self._next_stamp()
        info = {"event": "start", "episode": token, "suite": self._runner.suite,
                "task": env.task_name, "language": env.language, "init_state": self._runner.init_state,
                "max_steps": env.max_steps, "mode": self._mode, "first_stamp_ns": stamp}
        self._pub_episode.publish(String(data=json.dumps(info)))
        self._configure_timer()
        self._publish_obs(obs, stamp)
        self.get_logger().info(f"started episode {token}: {env.task_name} from init state "
                               f"{self._runner.init_state} ({self._mode})")

    def _stop_timer(self) -> None:
        if self._rt_timer is not None:
            self.destroy_timer(self._rt_timer)
            self._rt_timer = None

    def _configure_timer(self) -> None:
        self._stop_timer()
        if self._mode == "realtime":
            self._rt_timer = self.create_timer(1.0 / self._param("control_rate_hz"), self._realtime_tick)

    def _end_episode(self, reason: str | None = None) -> None:
        self._waiting_stamp = None
        out = self._runner.outcome(reason)
        self._publish_outcome(out)
        self.get_logger().info(f"episode {out['episode']} ended: {out['reason']} after {out['steps']} steps "
                               f"(success={out['success']})")
        self._stop_timer()
        if self._param("auto_advance"):
            self._advance_init_state()
            self._start_episode()

    def _advance_init_state(self) -> None:
        n = self._ensure_env().n_init_states
        self.set_parameters([Parameter("init_state", value=(self._param("init_state") + 1) % n)])

    def _publish_outcome(self, out: dict) -> None:
        out["held_steps"] = self._held
        self._pub_outcome.publish(String(data=json.dumps(out)))

    # ----------------------------------------------------------------------------- stepping
    def _next_stamp(self) -> int:
        # wall-clock stamps (so a policy can bound staleness), strictly increasing (so lockstep can
        # match them and a late message of a previous step is recognisably old)
        self._last_stamp = max(self.get_clock().now().nanoseconds, self._last_stamp + 1)
        return self._last_stamp

    def _publish_obs(self, obs: dict, stamp: int) -> None:
        msgs = [
            (self._pub_img["agentview"], convert.array_to_image(obs["agentview"], stamp, "agentview")),
            (self._pub_img["wrist"], convert.array_to_image(obs["wrist"], stamp, "wrist")),
            (self._pub_joints, convert.arrays_to_joint_state(obs["joint_pos"], obs["gripper"], stamp)),
        ]
        for pub, m in msgs:
            pub.publish(m)
        self._last_msgs, self._last_pub = msgs, time.monotonic()
        if self._mode == "lockstep":
            self._waiting_stamp = stamp

    def _step(self, action: np.ndarray) -> None:
        t0 = time.perf_counter()
        try:
            obs, done = self._runner.step(action)
        except ValueError as exc:  # non-finite or wrong shape (convert already checks both)
            self._bad_actions += 1
            self.get_logger().error(f"action rejected by the simulator: {exc}")
            if self._mode == "lockstep":  # no other answer will come for this observation
                self._end_episode(reason=f"invalid action: {exc}")
            return
        self._step_s.add(time.perf_counter() - t0)
        self._rate.tick(time.monotonic_ns())
        self._hold_gripper = float(action[-1])
        if done:
            self._end_episode()
        else:
            self._publish_obs(obs, self._next_stamp())

    def _on_action(self, msg: JointState) -> None:
        try:
            action = convert.msg_to_action(msg, convert.wire_contract().action_topic)
        except ConversionError as exc:
            self._bad_actions += 1
            self.get_logger().warning(f"dropping malformed action: {exc}", throttle_duration_sec=2.0)
            return
        if self._runner is None or not self._runner.active:
            return
        stamp = convert.stamp_to_ns(msg.header.stamp)
        if self._mode == "lockstep":
            if stamp == self._waiting_stamp:
                self._waiting_stamp = None
                self._step(action)
        else:
            self._latest_action = action

    def _realtime_tick(self) -> None:
        if self._runner is None or not self._runner.active:
            return
        action = self._latest_action
        if action is None:  # no answer since the last step: hold still
            action = np.array([0.0] * 6 + [self._hold_gripper])
            self._held += 1
        self._latest_action = None
        self._step(action)

    def _resend_tick(self) -> None:
        if self._mode != "lockstep" or self._waiting_stamp is None:
            return
        if time.monotonic() - self._last_pub > self._param("resend_s"):
            for pub, m in self._last_msgs:
                pub.publish(m)
            self._last_pub = time.monotonic()
            self._resends += 1
            self.get_logger().warning(f"no action answered observation {self._waiting_stamp} within "
                                      f"{self._param('resend_s')} s: re-sent it", throttle_duration_sec=5.0)

    # ----------------------------------------------------------------------------- services
    def _srv_reset(self, request, response):
        return self._run_service(response, self._start_episode)

    def _srv_next(self, request, response):
        def go():
            self._advance_init_state()
            return self._start_episode()
        return self._run_service(response, go)

    def _run_service(self, response, fn):
        try:
            response.message = fn()
            response.success = True
        except Exception as exc:  # a bad task name etc.: report, keep running
            response.success, response.message = False, f"{type(exc).__name__}: {exc}"
            self.get_logger().error(response.message)
        return response

    # ----------------------------------------------------------------------------- diagnostics
    def _publish_diagnostics(self) -> None:
        r = self._runner
        st = DiagnosticStatus(name=f"{self.get_name()}: simulator", hardware_id="libero")
        st.level, st.message = DiagnosticStatus.OK, "running" if (r and r.active) else "idle"
        values = {
            "mode": self._mode, "achieved_rate_hz": f"{self._rate.rate_hz(time.monotonic_ns()):.2f}",
            "sim_step_ms_p50": f"{self._step_s.percentile(50) * 1e3:.1f}",
            "episode": str(r.episode if r else -1), "step": str(r.steps if r else 0),
            "resends": str(self._resends), "bad_actions": str(self._bad_actions),
        }
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)

    def destroy_node(self):
        if self._env is not None:
            self._env.close()
            self._env = None
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run robossm_ros sim_bridge_node``."""
    return spin_node(SimBridgeNode, "sim_bridge_node", args, startup_errors=(ValueError,), usage=usage,
                     parameter_types={p.name: p.type_name for p in parameters()})


if __name__ == "__main__":
    sys.exit(main())
