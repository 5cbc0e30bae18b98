"""What the bag modules share: they import no ROS."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def test_core_does_not_import_ros():
    code = ("import sys, robossm_ros.data.bag_format, robossm_ros.data.bag_integrity, "
            "robossm_ros.data.bag_write, robossm_ros.data.bag_messages, robossm_ros.data.bag_read, "
            "robossm_ros.data.bag_discovery, robossm_ros.data.bag_summary, robossm_ros.data.cli, "
            "robossm_ros.data.contract; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', 'std_msgs')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2],
                   env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})

