"""What the latency probe can send as a robot's client: camera formats and joint-state layouts.

ROS-free (``robossm bench ros`` builds its options from these without importing rclpy); the probe that
sends them is robossm_ros.ros.latency_probe.
"""
from __future__ import annotations

CAMERA_FORMATS = ("bgr8", "rgba8", "jpeg", "png")
RAW_FORMATS = ("bgr8", "rgba8")
"""Sent as sensor_msgs/Image; the others as sensor_msgs/CompressedImage on ``<camera topic>/compressed``."""
JOINT_LAYOUTS = ("contract", "robot")
EXTRA_JOINTS = ("torso_lift_joint", "head_pan_joint", "head_tilt_joint", "base_caster_joint")
"""The joints a ``robot`` joint layout adds to the contract's (sent first; the node must ignore them)."""
