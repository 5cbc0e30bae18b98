"""robossm_ros: in-context imitation learning with Longhorn state-space policies, served over ROS 2.

Layers, with arrows that run one way:

- the core (``models``, ``data``, ``sim``, ``train``, ``eval`` and the top-level helper modules) is
  ROS-free: importing it never imports rclpy, and it never imports the ROS side;
- the ROS side: ``nodes`` (the executables and their pure helpers) and ``ros`` (the harness that runs
  them from outside: launcher, over-ROS evaluation, latency probe); ``nodes`` never imports ``ros``;
- the entry points, ``cli`` and ``bench``, use both.
"""

__version__ = "0.1.0"
