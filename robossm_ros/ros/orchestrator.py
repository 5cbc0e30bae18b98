"""The evaluation's own rclpy node: waits for the node processes, drives episodes, collects outcomes.

Used by ``robossm eval --over-ros`` (robossm_ros.ros.eval_over_ros). policy_node is a lifecycle node
started unconfigured: this node configures it (a refusal is reported with the reason the node logged)
and activates it, and at the end deactivates and shuts it down, through its ~/change_state service.
Episodes are started through the bridge's services; the bridge itself calls the policy's ``~/reset``
before each episode's first observation (its ``policy_reset_service`` parameter), so this node never
races the two.

The nodes run in a namespace of their own (the launcher's ``__ns`` remap) and this node joins it, so every
name it drives (``policy_node/change_state``, ``sim_bridge_node/reset``) is this run's node, never another
run's on the same domain. No wait on a node is unbounded: a node process that exits fails the wait with
its log; one that is stopped (SIGSTOP, a debugger) for ``stall_s`` fails it at any time (start-up and
service calls included, which are also bounded by their timeouts: a node's executor is busy inside them,
a configure loading a checkpoint, a bridge's first reset building its scene, for many seconds on a loaded
machine); and while an episode runs (from the bridge's answer to its reset to the episode's outcome) each node must
be heard on ``diagnostics`` at least every ``stall_s`` and the bridge's step must advance within
``PROGRESS_FACTOR * stall_s`` (:class:`~robossm_ros.ros.liveness.Heartbeats`). A wait that sees otherwise
raises :class:`~robossm_ros.ros.liveness.Stalled` naming the node.
"""
from __future__ import annotations

import reprlib
import threading
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from robossm_ros.data.parsing import load_json
from robossm_ros.eval.video import write_video
from robossm_ros.nodes import convert
from robossm_ros.nodes.discovery import default_local_discovery
from robossm_ros.ros.liveness import PROGRESS_FACTOR, STALL_S, Heartbeats, Stalled, describe_process, is_stopped

OUTCOME_QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Orchestrator:
    """A client node on its own Context, spun in a background thread.

    Args:
        domain_id: the nodes' ROS_DOMAIN_ID.
        processes: the NodeProcess objects to watch (a dead node fails the wait with its log); their
            names are the nodes' names.
        video_dir: write one GIF of the agentview camera per episode here (None: no video).
        namespace: the nodes' namespace ("/robossm_eval_..."; "": the root); service and topic names
            below are relative to it.
        stall_s: a node silent (or stopped) for this long is stalled (see the module docstring).
    """

    def __init__(self, domain_id: int, processes, video_dir: str | None = None, namespace: str = "",
                 stall_s: float = STALL_S):
        self.processes = processes
        self.stall_s = float(stall_s)
        self.ctx = rclpy.Context()
        default_local_discovery()  # DDS on loopback unless the user set a discovery range
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("robossm_eval_over_ros", namespace=namespace or None, context=self.ctx)
        self.outcomes: dict[int, dict] = {}
        self.heartbeats = Heartbeats([p.name for p in processes], stall_s, progress_s=PROGRESS_FACTOR * stall_s)
        self._stopped_since: dict[int, float] = {}
        self.node.create_subscription(String, "episode_outcome", self._on_outcome, OUTCOME_QOS)
        self.node.create_subscription(DiagnosticArray, "diagnostics", self._on_diagnostics, 10)
        self.video_dir = Path(video_dir) if video_dir else None
        self.frames: dict[int, list] = {}
        self._episode_now = -1
        if self.video_dir is not None:
            self.node.create_subscription(Image, convert.wire_contract().agentview_topic, self._on_frame,
                                          qos_profile_sensor_data)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # raised by shutdown
            pass

    # ------------------------------------------------------------------ callbacks
    def _on_outcome(self, msg: String) -> None:
        # anyone on the domain may publish here: parsed with the bounded loader (no recursion past 32 levels),
        # and a bad one is quoted short, so neither a deep nor a huge message can end the spin thread
        try:
            out = load_json(msg.data)
            self.outcomes[int(out["episode"])] = out
        except (ValueError, KeyError, TypeError, AttributeError, IndexError):
            self.node.get_logger().warning(f"ignoring malformed episode_outcome {reprlib.repr(msg.data)}")

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = st.name.split(": ", 1)[0]
            values = {kv.key: kv.value for kv in st.values} | {"_message": st.message}
            # the bridge reports its episode and step: its progress
            progress = (values["episode"], values["step"]) if "step" in values and "episode" in values else None
            self.heartbeats.beat(name, progress, values)

    def _on_frame(self, msg: Image) -> None:
        frames = self.frames.setdefault(self._episode_now, [])
        stamp = convert.stamp_to_ns(msg.header.stamp)
        if frames and frames[-1][0] == stamp:  # a re-sent observation
            return
        try:
            frames.append((stamp, convert.image_to_array(msg, "agentview")))
        except convert.ConversionError as exc:
            self.node.get_logger().warning(f"video: {exc}", throttle_duration_sec=5.0)

    # ------------------------------------------------------------------ waiting
    def _check_alive(self) -> None:
        """Every wait's check: a node exited (RuntimeError with its log), or stopped or stalled (Stalled)."""
        for p in self.processes:
            if not p.alive():
                log = p.log_text()
                # spin_node's start-up error is one line "name: why": lead with it
                why = [ln for ln in log.splitlines() if ln.startswith(f"{p.name}: ")]
                head = (f"{p.name} failed to start: {why[-1][len(p.name) + 2:]}" if why and p.proc.returncode == 2
                        else f"{p.name} exited with code {p.proc.returncode}")
                raise RuntimeError(f"{head} (log {p.log_path}); its last output:\n{log}")
        now = time.monotonic()
        for p in self.processes:  # before the heartbeats are armed too: start-up, lifecycle calls
            if is_stopped(p.pid):
                since = self._stopped_since.setdefault(p.pid, now)
                if now - since > self.stall_s:
                    raise Stalled(p.name, "stopped", f"{p.name} stalled: {describe_process(p.pid)} "
                                                     f"(for {now - since:.1f} s)")
            else:
                self._stopped_since.pop(p.pid, None)
        stall = self.heartbeats.stalled()
        if stall is not None:
            raise Stalled(stall.name, stall.kind, self._stall_line(stall))

    def _stall_line(self, stall) -> str:
        if stall.kind == "silent":
            proc = next((p for p in self.processes if p.name == stall.name), None)
            return stall.line() + (f"; {describe_process(proc.pid)}" if proc is not None else "")
        values = self.heartbeats.last.get(stall.name, {})
        line = (f"{stall.name} stalled: its episode {values.get('episode', '?')} stayed at step "
                f"{values.get('step', '?')} for {stall.age_s:.1f} s")
        if values.get("mode") == "lockstep":
            line += " (lockstep: no action answered its observation)"
        others = [f'{n} reports "{v["_message"]}"' for n, v in self.heartbeats.last.items()
                  if n != stall.name and v.get("_message")]
        return line + ("; " + "; ".join(others) if others else "")

    def _wait_future(self, fut, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while not fut.done():
            self._check_alive()
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.01)
        return fut.result()

    def _wait_service(self, client, name: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not client.service_is_ready():
            self._check_alive()
            if time.monotonic() > deadline:
                raise RuntimeError(f"service {name} did not come up within {timeout_s:.0f} s")
            time.sleep(0.05)

    def call(self, srv_type, name: str, request=None, timeout_s: float = 60.0):
        """Call a service (waiting for it to exist) and return its response."""
        client = self.node.create_client(srv_type, name)
        try:
            self._wait_service(client, name, timeout_s)
            return self._wait_future(client.call_async(request or srv_type.Request()), timeout_s, name)
        finally:
            self.node.destroy_client(client)

    def lifecycle(self, node: str, transition: str, timeout_s: float) -> bool:
        """Ask lifecycle node ``node`` (e.g. "policy_node", relative to the namespace) for ``transition``
        ("configure", "activate", "deactivate", "cleanup", "shutdown"); True if it succeeded."""
        ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
               "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
        req = ChangeState.Request()
        if transition == "shutdown":
            req.transition.label = "shutdown"  # the shutdown transition of whichever state it is in
        else:
            req.transition.id = ids[transition]
        try:
            return bool(self.call(ChangeState, f"{node}/change_state", req, timeout_s).success)
        except RuntimeError as exc:
            if "did not come up" not in str(exc):
                raise
            raise RuntimeError(f"{exc}: a {node.strip('/')} built before it became a lifecycle node has no such "
                               "service - rebuild the colcon install (bash .ci/setup.sh, or colcon build)") from None

    def configure_and_activate(self, timeout_s: float, node: str = "policy_node") -> None:
        """configure (load, prefill) then activate ``node``.

        Raises:
            RuntimeError: a transition failed, leading with the reason the node logged
                ("configure failed: ..."), or the node died.
        """
        name = node.strip("/")
        for transition in ("configure", "activate"):
            if not self.lifecycle(node, transition, timeout_s):
                proc = next((p for p in self.processes if p.name == name), None)
                log = proc.log_text() if proc is not None else ""
                why = [ln.split(f"{transition} failed: ", 1)[1] for ln in log.splitlines()
                       if f"{transition} failed: " in ln]
                where = f" (log {proc.log_path})" if proc is not None else ""
                raise RuntimeError(f"{name} failed to {transition}: {why[-1] if why else 'see its log'}{where}")

    def finish(self, node: str = "policy_node", timeout_s: float = 20.0) -> None:
        """Deactivate and shut down ``node`` (it exits); best effort, the launcher stops it anyway."""
        try:
            if self.lifecycle(node, "deactivate", timeout_s):
                self.lifecycle(node, "shutdown", timeout_s)
        except (RuntimeError, TimeoutError):
            pass

    def wait_ready(self, timeout_s: float) -> None:
        """Configure and activate policy_node, then wait until both nodes offer ``~/reset`` (loaded,
        prefilled, simulator built)."""
        deadline = time.monotonic() + timeout_s
        self.configure_and_activate(timeout_s)
        for name in ("policy_node/reset", "sim_bridge_node/reset"):
            client = self.node.create_client(Trigger, name)
            try:
                self._wait_service(client, name, max(0.0, deadline - time.monotonic()))
            finally:
                self.node.destroy_client(client)

    # ------------------------------------------------------------------ episodes
    def set_bridge_init_state(self, init: int) -> None:
        req = SetParameters.Request(parameters=[Parameter("init_state", value=int(init)).to_parameter_msg()])
        res = self.call(SetParameters, "sim_bridge_node/set_parameters", req)
        if not res.results[0].successful:
            raise RuntimeError(f"sim_bridge_node rejected init_state={init}: {res.results[0].reason}")

    def run_episode(self, k: int, init: int, timeout_s: float) -> dict:
        """Start the bridge's episode ``k`` from init state ``init``; return its outcome record.

        Raises:
            Stalled: a node stalled meanwhile; TimeoutError: the episode outlasted ``timeout_s``.
        """
        self.set_bridge_init_state(init)
        self._episode_now = k
        res = self.call(Trigger, "sim_bridge_node/reset")
        if not res.success:
            raise RuntimeError(f"sim_bridge_node could not start episode {k}: {res.message}")
        deadline = time.monotonic() + timeout_s
        self.heartbeats.arm()  # from here both nodes' executors are free: each must be heard, the step advance
        try:
            while k not in self.outcomes:
                self._check_alive()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"episode {k} (init state {init}) did not end within {timeout_s:.0f} s")
                time.sleep(0.02)
        finally:
            self.heartbeats.disarm()
        frames = [f for _, f in self.frames.pop(k, [])]
        if self.video_dir is not None and frames:
            write_video(self.video_dir / f"episode_{k:03d}_init_{init:02d}.gif", frames)
        return self.outcomes[k]

    def close(self) -> None:
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.ctx)
        self._thread.join(timeout=5)
        self.node.destroy_node()

    def __enter__(self) -> "Orchestrator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
