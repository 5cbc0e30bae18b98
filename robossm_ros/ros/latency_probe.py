"""Measure policy_node over DDS: observation-to-action latency and the achieved control rate.

A probe node (this process) publishes observation triples (frames of a real demo bag, stamped with
the current time) to a ``policy_node`` process and receives its actions; since an action carries the
stamp of the observation it answers, latency = receive time - that stamp, on one host clock.

- lockstep: the node answers each observation as it completes, so latency = DDS transport of two
  images + joint state there and the action back, conversion, and one policy step;
- realtime: the node's own 20 Hz timer decides when to act (latency then also includes the wait for
  the next tick, 0-50 ms); the achieved rate is actions received per second over the whole run.

With ``cameras`` the probe plays a robot's cameras instead, each camera its own size and format: each
frame is the demo frame upscaled into the centre of an H x W picture (a colour gradient around it, which
the node's centred crop cuts away), published as a raw bgr8 or rgba8 sensor_msgs/Image (reliable: Fast
DDS loses best-effort frames over its 512 KB shared-memory segment between processes) or as a JPEG or
PNG sensor_msgs/CompressedImage (best effort) on ``<camera topic>/compressed``; the node's conversion of
each frame is then part of the latency. With ``joint_layout="robot"`` the joint states are a robot's:
the contract's joints in another order, with extra joints the node must ignore (it matches by name).

Used by ``robossm bench ros`` (robossm_ros/bench/ros_latency.py).
"""
from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from PIL import Image as PILImage
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, JointState

from robossm_ros.nodes import convert
from robossm_ros.nodes.discovery import default_local_discovery
from robossm_ros.nodes.sync import INPUTS
from robossm_ros.ros.camera_spec import CAMERA_FORMATS, EXTRA_JOINTS, JOINT_LAYOUTS, RAW_FORMATS
from robossm_ros.ros.liveness import STALL_S, Heartbeats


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


RELIABLE_DEPTH = 2


def robot_frame(small: np.ndarray, hw: tuple[int, int], seed: int = 0) -> np.ndarray:
    """``small`` (S, S, 3) upscaled (nearest) into the centred square of an ``hw`` RGB frame, a colour
    gradient around it."""
    h, w = hw
    side = min(h, w)
    rng = np.random.default_rng(seed)
    xx = np.linspace(0, 1, w)[None, :, None]
    yy = np.linspace(0, 1, h)[:, None, None]
    big = np.array(np.broadcast_to((rng.uniform(0, 255, 3) * xx + rng.uniform(0, 255, 3) * (1 - yy))
                                   .clip(0, 255).astype(np.uint8), (h, w, 3)))
    y0, x0 = (h - side) // 2, (w - side) // 2
    big[y0: y0 + side, x0: x0 + side] = np.asarray(PILImage.fromarray(small).resize((side, side),
                                                                                  PILImage.Resampling.NEAREST))
    return big


def camera_messages(frames: np.ndarray, hw: tuple[int, int], fmt: str, n: int = 20, quality: int = 90) -> list:
    """The first ``n`` of ``frames`` (T, S, S, 3) as a robot camera's messages (see the module docstring)."""
    if fmt not in CAMERA_FORMATS:
        raise ValueError(f"camera format must be one of {CAMERA_FORMATS}, got {fmt!r}")
    out = []
    for k in range(min(n, frames.shape[0])):
        big = robot_frame(frames[k], hw, seed=k)
        if fmt == "bgr8":
            out.append(Image(height=hw[0], width=hw[1], encoding="bgr8", step=3 * hw[1],
                             data=np.ascontiguousarray(big[:, :, ::-1]).tobytes()))
        elif fmt == "rgba8":
            rgba = np.concatenate([big, np.full(big.shape[:2] + (1,), 255, np.uint8)], axis=2)
            out.append(Image(height=hw[0], width=hw[1], encoding="rgba8", step=4 * hw[1], data=rgba.tobytes()))
        else:
            buf = io.BytesIO()
            if fmt == "jpeg":
                PILImage.fromarray(big).save(buf, "JPEG", quality=quality)
            else:
                PILImage.fromarray(big).save(buf, "PNG")
            out.append(CompressedImage(format=f"rgb8; {fmt} compressed bgr8", data=buf.getvalue()))
    return out


def joint_state(proprio: np.ndarray, stamp_ns: int, layout: str = "contract") -> JointState:
    """One (9,) proprio row as the probe's JointState: the contract's (``contract``), or a robot's
    (``robot``: :data:`EXTRA_JOINTS` first, then the contract's joints in reverse order)."""
    msg = convert.arrays_to_joint_state(proprio[:7], proprio[7:], stamp_ns)
    if layout == "robot":
        msg.name = list(EXTRA_JOINTS) + list(reversed(msg.name))
        msg.position = [0.1 * (i + 1) for i in range(len(EXTRA_JOINTS))] + list(reversed(msg.position))
    elif layout != "contract":
        raise ValueError(f"joint layout must be one of {JOINT_LAYOUTS}, got {layout!r}")
    return msg


def observation_messages(frames: dict[str, np.ndarray], cam_msgs: dict[str, list] | None,
                         joint_layout: str) -> list[tuple]:
    """One (agentview, wrist, joint_states) message triple per frame of ``frames``, made before the run: the
    publishing loop only stamps and sends them, so the latency it measures starts where a camera driver's
    would (at the stamp, the message made) and holds none of the probe's own conversions.

    Args:
        frames: as :func:`probe` takes them.
        cam_msgs: {camera: robot-camera messages} to cycle through (:func:`camera_messages`), or None: the
            frames as they are, rgb8 Images.
        joint_layout: see :func:`joint_state`.
    """
    triples = []
    for k in range(frames["agentview"].shape[0]):
        if cam_msgs is None:
            cams = [convert.array_to_image(frames[cam][k], 0) for cam in INPUTS[:2]]
        else:
            cams = [cam_msgs[cam][k % len(cam_msgs[cam])] for cam in INPUTS[:2]]
        triples.append((*cams, joint_state(frames["proprio"][k], 0, joint_layout)))
    return triples


def probe(domain_id: int, frames: dict[str, np.ndarray], publish_rate_hz: float, duration_s: float,
          mode: str, warmup_s: float = 3.0, node_name: str = "policy_node",
          cameras: dict[str, tuple[tuple[int, int], str]] | None = None, camera_reliable: bool = True,
          joint_layout: str = "contract", alive: Callable[[], bool] | None = None,
          stall_s: float = STALL_S) -> ProbeResult:
    """Publish observations at ``publish_rate_hz`` for ``duration_s`` and time the answers.

    Args:
        domain_id: the domain the policy node runs on.
        frames: {"agentview": (T,H,W,3), "wrist": (T,H,W,3), "proprio": (T,9)} cycled through.
        publish_rate_hz: observation rate (a camera's rate).
        duration_s: measured run length (after ``warmup_s`` unmeasured seconds).
        mode: the node's mode ("lockstep" or "realtime"), for the record.
        cameras: {"agentview": ((H, W), format), "wrist": ((H, W), format)}: publish robot-sized camera
            frames (see the module docstring), format one of :data:`CAMERA_FORMATS`; None: the frames as
            they are, rgb8.
        camera_reliable: raw frames published reliably (needed with Fast DDS's default transports, see
            config/fastdds_large_frames.xml); False: best effort, as a camera driver's sensor-data QoS.
        joint_layout: "contract" or "robot" (see :func:`joint_state`).
        alive: whether the policy node's process still runs; once it is false the probe stops at once.
        stall_s: once the node has subscribed, its diagnostics (every second) must arrive at least this often.

    Raises:
        RuntimeError: ``alive`` turned false (the node exited), or the node stalled (no diagnostics for
            ``stall_s``: stopped, or its executor blocked), naming it.
        TimeoutError: the node did not subscribe within 300 s.
    """
    beats = Heartbeats([node_name], stall_s)

    def check_alive() -> None:
        if alive is not None and not alive():
            raise RuntimeError(f"{node_name} exited (see its log)")
        stall = beats.stalled()
        if stall is not None:  # a stopped or blocked node would otherwise leave a silent gap in the figures
            raise RuntimeError(stall.line())

    ctx = rclpy.Context()
    default_local_discovery()  # DDS on loopback unless the user set a discovery range
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("robossm_latency_probe", context=ctx)
    c = convert.wire_contract()
    cam_msgs = None
    topic = {"agentview": c.agentview_topic, "wrist": c.wrist_topic}
    if cameras is None:
        pubs = {cam: node.create_publisher(Image, topic[cam], qos_profile_sensor_data) for cam in topic}
    else:
        cam_msgs = {cam: camera_messages(frames[cam], *cameras[cam]) for cam in topic}
        reliable = QoSProfile(depth=RELIABLE_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {}
        for cam in topic:
            if cameras[cam][1] not in RAW_FORMATS:
                pubs[cam] = node.create_publisher(CompressedImage, topic[cam] + "/compressed", qos_profile_sensor_data)
            else:
                pubs[cam] = node.create_publisher(Image, topic[cam], reliable if camera_reliable else qos_profile_sensor_data)
    triples = observation_messages(frames, cam_msgs, joint_layout)  # an unknown layout fails here, before any traffic
    pubs["joint_states"] = node.create_publisher(JointState, c.joint_states_topic, qos_profile_sensor_data)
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
                beats.beat(node_name)

    node.create_subscription(JointState, c.action_topic, on_action, 100)
    node.create_subscription(DiagnosticArray, "diagnostics", on_diag, 10)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spin = threading.Thread(target=lambda: _spin(executor), daemon=True)
    spin.start()
    try:
        deadline = time.monotonic() + 300  # start-up may include compiling the step
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            check_alive()  # a node that failed to start ends the wait at once, not after 300 s
            if time.monotonic() > deadline:
                raise TimeoutError("policy_node did not subscribe to the observation topics within 300 s")
            time.sleep(0.05)
        beats.arm()  # subscribed: configured, so its diagnostics timer runs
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
            header_stamp = convert.ns_to_stamp(stamp)
            for name, m in zip(INPUTS, triples[i % len(triples)]):
                m.header.stamp = header_stamp
                pubs[name].publish(m)
            if time.monotonic() >= t_measure:
                sent_stamps.append(stamp)
            if i % 20 == 0:
                check_alive()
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
