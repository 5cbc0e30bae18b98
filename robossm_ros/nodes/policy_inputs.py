"""policy_node's subscriptions: every message converted and handed on, or dropped, counted and logged.

Camera frames are fitted to the checkpoint's image (:class:`~robossm_ros.nodes.camera.CameraFit`: crop box or
centre crop, then resize), joint states are matched by ``proprio_joint_names`` (a message naming one of
them twice is dropped, as a bag naming a joint twice is refused: one rule,
:func:`~robossm_ros.data.contract.duplicate_names_problem`); each camera, joint_states and the action must
resolve to topics of their own (configure refuses two on one). Each converted sample goes to the recorder
(a recording sees every observation) and to the control loop. A message that does not convert never ends the
node: it is counted (``dropped_<input>``) and logged, throttled, and the control
loop's "no action" then says why that input is absent.
"""
from __future__ import annotations

import time

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, JointState
from std_msgs.msg import String

from robossm_ros.data.contract import duplicates
from robossm_ros.data.episode import CAMERAS
from robossm_ros.nodes import convert
from robossm_ros.nodes.camera import CameraFit, check_crop_box
from robossm_ros.nodes.convert import ConversionError, UnsupportedEncodingError

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE_CAMERA = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
"""<camera>.reliability reliable: the newest frames only (keep last 2), but none lost in transit."""


class PolicyInputs:
    """The inputs of one policy_node.

    Args:
        node: the PolicyNode (its ``params``, ``recorder``, ``diag`` and ``control`` are used).
    """

    def __init__(self, node):
        self._node = node
        self.image_hw = (0, 0)  # the checkpoint's image size, every camera frame is fitted to
        self.fits: dict[str, CameraFit] = {}
        self.joint_names: tuple[str, ...] = ()
        self.topic: dict[str, str] = {}  # input -> the topic it is read from

    def read_joint_names(self) -> None:
        """The robot's joint name of each proprio joint (a ValueError names what is wrong)."""
        self.joint_names = convert.proprio_joint_names(self._node.params("proprio_joint_names"))

    def fit_cameras(self, image_hw: tuple[int, int]) -> None:
        """Fit every camera to the checkpoint's (H, W) (a ValueError names a bad crop box)."""
        self.image_hw = image_hw
        self.fits = {cam: self._camera_fit(cam) for cam in CAMERAS}

    def _camera_fit(self, cam: str) -> CameraFit:
        p, (h, w) = self._node.params, self.image_hw
        box = check_crop_box(p(f"{cam}.crop_box"))
        if box is not None and box[2] * h != box[3] * w:
            self._node.get_logger().warning(
                f"{cam}.crop_box {list(box)} is {box[2]}x{box[3]}, not the checkpoint's aspect ratio "
                f"({w}x{h}): {cam} images are stretched")
        return CameraFit(self.image_hw, box, p(f"{cam}.interpolation"))

    def summary(self) -> str:
        """How each camera is read and fitted, for the "ready" line."""
        p, parts = self._node.params, []
        for cam in CAMERAS:
            box = self.fits[cam].crop_box
            parts.append(f"{cam} {p(f'{cam}.transport')} {p(f'{cam}.reliability')} -> "
                         f"{self.image_hw[1]}x{self.image_hw[0]} "
                         f"({'centre crop' if box is None else 'crop ' + str(list(box))}, "
                         f"{self.fits[cam].interpolation})")
        return ", ".join(parts)

    def subscribe(self) -> list:
        """Create the subscriptions (relative topic names, the contract's); returns them."""
        node, c = self._node, convert.wire_contract()
        self.topic = {"agentview": c.agentview_topic, "wrist": c.wrist_topic,
                      "joint_states": c.joint_states_topic, "action": c.action_topic}
        for cam in CAMERAS:
            if node.params(f"{cam}.transport") == "compressed":
                self.topic[cam] += "/compressed"  # image_transport's name for the compressed stream
        self._check_own_topics()
        subs = []
        for cam in CAMERAS:
            msg_type = CompressedImage if node.params(f"{cam}.transport") == "compressed" else Image
            qos = qos_profile_sensor_data if node.params(f"{cam}.reliability") == "best_effort" else RELIABLE_CAMERA
            subs.append(node.create_subscription(msg_type, self.topic[cam], lambda m, n=cam: self.on_image(n, m), qos))
        subs.append(node.create_subscription(JointState, c.joint_states_topic, self.on_joints, qos_profile_sensor_data))
        subs.append(node.create_subscription(String, "episode", self.on_episode, LATCHED))
        return subs

    def _check_own_topics(self) -> None:
        """Each camera, joint_states and the action on a topic of its own, as remapped (launch arguments such
        as ``agentview_topic`` remap them): two cameras on one topic would feed one camera's frames as both,
        joint_states on the action topic would read the node's own actions.

        Raises:
            ValueError: naming the inputs that share a topic, and the topic.
        """
        resolved = {k: self._node.resolve_topic_name(t) for k, t in self.topic.items()}
        keys = list(resolved)
        shared = duplicates(list(resolved.values()))
        if shared:
            parts = [f"{' and '.join(keys[i] for i in entries)} are both {topic!r}"
                     for topic, entries in shared.items()]
            raise ValueError(f"topics: {'; '.join(parts)} (as remapped); each camera, joint_states and the action "
                             f"need a topic of their own")

    def listen_to_actions(self):
        """Subscribe to the action topic, for a live demonstration's actions; returns the subscription.

        The node holds it only while recording: otherwise every action it publishes would come back to it,
        one more callback per control step in the executor that waits for the next observation."""
        return self._node.create_subscription(JointState, self.topic["action"], self.on_action,
                                              qos_profile_sensor_data)

    def _drop(self, name: str, exc: Exception) -> None:
        node = self._node
        node.diag.dropped[name] += 1
        if name in node.control.sync.inputs:  # "no action" (log and diagnostics) then says why it is absent
            node.control.sync.dropped(name, str(exc))
        if isinstance(exc, UnsupportedEncodingError):  # its own call site: never hidden by other drops
            node.diag.problem = f"cannot use this camera: {exc}"
            node.get_logger().warning(f"cannot use this camera: {exc}", throttle_duration_sec=5.0)
        else:
            node.get_logger().warning(f"dropping malformed message: {exc}", throttle_duration_sec=2.0)

    def on_image(self, name: str, msg: Image | CompressedImage) -> None:
        t0 = time.perf_counter()
        try:
            img = convert.camera_msg_to_array(msg, self.topic[name], self.fits[name])
        except ConversionError as exc:
            return self._drop(name, exc)
        self._node.diag.convert_ms[name].add((time.perf_counter() - t0) * 1e3)
        self._put(name, convert.stamp_to_ns(msg.header.stamp), img)

    def on_joints(self, msg: JointState) -> None:
        try:
            value = convert.joint_state_to_arrays(msg, self.topic["joint_states"], self.joint_names)
        except ConversionError as exc:
            return self._drop("joint_states", exc)
        self._put("joint_states", convert.stamp_to_ns(msg.header.stamp), value)

    def on_action(self, msg: JointState) -> None:
        recorder = self._node.recorder
        if not recorder.active:
            return  # a message still in flight when the recording ended
        try:
            action = convert.msg_to_action(msg, self.topic["action"])
        except ConversionError as exc:
            return self._drop("action", exc)
        recorder.put_action(convert.stamp_to_ns(msg.header.stamp), action)

    def _put(self, name: str, stamp: int, value) -> None:
        self._node.recorder.put_obs(name, stamp, value)  # a recording sees every observation, active or not
        self._node.control.put(name, stamp, value)

    def on_episode(self, msg: String) -> None:
        try:
            info, episode = convert.parse_episode_announcement(msg.data)
        except ValueError as exc:
            self._node.get_logger().warning(f"episode: {exc}", throttle_duration_sec=5.0)
            return
        self._node.control.episode_announced(info, episode)
