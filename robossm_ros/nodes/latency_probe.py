"""Measure policy_node over DDS: observation-to-action latency and the achieved control rate.

A probe node (this process) publishes observation triples (frames of a real demo bag, stamped with
the current time) to a ``policy_node`` process and receives its actions; since an action carries the
stamp of the observation it answers, latency = receive time - that stamp, on one host clock.

- lockstep: the node answers each observation as it completes, so latency = DDS transport of two
  images + joint state there and the action back, conversion, and one policy step;
- realtime: the node's own 20 Hz timer decides when to act (latency then also includes the wait for
  the next tick, 0-50 ms); the achieved rate is actions received per second over the whole run.

Used by ``robossm bench ros`` (robossm_ros/bench/ros_latency.py).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np


@dataclass
class ProbeResult:
    mode: str
    sent: int
    answered: int
    duration_s: float
    latency_ms: list[float]
    diagnostics: dict[str, str]

    def summary(self) -> dict:
        lat = np.asarray(self.latency_ms) if self.latency_ms else np.full(1, np.nan)
        return {
            "mode": self.mode, "observations_sent": self.sent, "actions_received": self.answered,
            "duration_s": round(self.duration_s, 2),
            "achieved_rate_hz": round(self.answered / self.duration_s, 2) if self.duration_s else 0.0,
            "latency_ms_p50": round(float(np.percentile(lat, 50)), 2),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 2),
            "latency_ms_max": round(float(np.max(lat)), 2),
            "node_diagnostics": self.diagnostics,
        }


def probe(domain_id: int, frames: dict[str, np.ndarray], publish_rate_hz: float, duration_s: float,
          mode: str, warmup_s: float = 3.0, node_name: str = "policy_node") -> ProbeResult:
    """Publish observations at ``publish_rate_hz`` for ``duration_s`` and time the answers.

    Args:
        domain_id: the domain the policy node runs on.
        frames: {"agentview": (T,H,W,3), "wrist": (T,H,W,3), "proprio": (T,9)} cycled through.
        publish_rate_hz: observation rate (a camera's rate).
        duration_s: measured run length (after ``warmup_s`` unmeasured seconds).
        mode: the node's mode ("lockstep" or "realtime"), for the record.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, JointState

    from robossm_ros.nodes import convert
    from robossm_ros.nodes.launcher import default_local_discovery

    ctx = rclpy.Context()
    default_local_discovery()  # DDS on loopback unless the user set a discovery range
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("robossm_latency_probe", context=ctx)
    c = convert.wire_contract()
    pubs = {"agentview": node.create_publisher(Image, c.agentview_topic, qos_profile_sensor_data),
            "wrist": node.create_publisher(Image, c.wrist_topic, qos_profile_sensor_data),
            "joint_states": node.create_publisher(JointState, c.joint_states_topic, qos_profile_sensor_data)}
    received: dict[int, int] = {}  # obs stamp -> receive time (ns)
    diagnostics: dict[str, str] = {}
    lock = threading.Lock()

    def on_action(msg):
        t = time.time_ns()
        with lock:
            received.setdefault(convert.stamp_to_ns(msg.header.stamp), t)

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith(node_name):
                diagnostics.update({kv.key: kv.value for kv in st.values})

    node.create_subscription(JointState, c.action_topic, on_action, 100)
    node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spin = threading.Thread(target=lambda: _spin(executor), daemon=True)
    spin.start()
    try:
        deadline = time.monotonic() + 300  # start-up may include compiling the step
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            if time.monotonic() > deadline:
                raise TimeoutError("policy_node did not subscribe to the observation topics within 300 s")
            time.sleep(0.05)
        n = frames["agentview"].shape[0]
        period = 1.0 / publish_rate_hz
        sent_stamps = []
        t_start = time.monotonic()
        t_measure = t_start + warmup_s
        t_end = t_measure + duration_s
        i = 0
        next_t = t_start
        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            if now < next_t:
                time.sleep(next_t - now)
            stamp = time.time_ns()
            k = i % n
            pubs["agentview"].publish(convert.array_to_image(frames["agentview"][k], stamp))
            pubs["wrist"].publish(convert.array_to_image(frames["wrist"][k], stamp))
            pubs["joint_states"].publish(convert.arrays_to_joint_state(frames["proprio"][k][:7],
                                                                       frames["proprio"][k][7:], stamp))
            if time.monotonic() >= t_measure:
                sent_stamps.append(stamp)
            i += 1
            next_t += period
            if next_t < time.monotonic() - period:  # fell behind: skip, as a camera drops frames
                next_t = time.monotonic()
        time.sleep(0.5)  # answers in flight
        with lock:
            lat = [(received[s] - s) / 1e6 for s in sent_stamps if s in received]
            answered = len(lat)
        time.sleep(1.1)  # one more diagnostics message
        return ProbeResult(mode, len(sent_stamps), answered, duration_s, lat, dict(diagnostics))
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
        spin.join(timeout=5)
        node.destroy_node()


def _spin(executor) -> None:
    try:
        executor.spin()
    except Exception:
        pass
