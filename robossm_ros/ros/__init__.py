"""The ROS-side harness: what runs the package's nodes from outside, for evaluation and measurement.

- :mod:`~robossm_ros.ros.launcher`: starts ``policy_node`` / ``sim_bridge_node`` as processes the way
  ``ros2 run`` does (leased domain, DDS on loopback, clean stop; ROS-free at import);
- :mod:`~robossm_ros.ros.orchestrator`: the evaluation's own rclpy node, which drives the policy
  node's lifecycle and the bridge's episodes;
- :mod:`~robossm_ros.ros.eval_over_ros`: ``robossm eval --over-ros``, the in-process evaluation
  reproduced through those nodes over DDS;
- :mod:`~robossm_ros.ros.latency_probe`: observation-to-action latency against a ``policy_node``
  (``robossm bench ros``).

The executables themselves and their pure helpers are :mod:`robossm_ros.nodes`. Arrows run one way:
this package uses ``nodes`` and the core; neither ever imports it (a test checks).
"""
