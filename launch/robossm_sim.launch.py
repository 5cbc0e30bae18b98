"""ros2 launch robossm_ros robossm_sim.launch.py checkpoint:=... prompt_bags:="['bags/...']"

The full loop on a ROS 2 machine that has ros2 launch: the LIBERO sim bridge as the robot and the
prompted policy node, talking over DDS. (Machines with only the PyPI wheels have no ros2 launch;
there robossm_ros.ros.launcher and `robossm eval --over-ros` do the same.)

policy_node is a managed (lifecycle) node, started as policy_node.launch.py starts it (its definition is
used from there): unconfigured (autostart false), asked to configure at once, and activated when
configure has brought it to inactive (activate:=false leaves that to you: `ros2 lifecycle set
/policy_node activate`), as the ros2/demos lifecycle launch files do.

Keep DDS on this host: export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST before launching (a launch
file can set it for its children too, which this one does).
"""
import importlib.util
from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from robossm_ros.sim.render_detail import RENDER_DETAIL
from robossm_ros.sim.suites import DEFAULT_SUITE


def _beside(name: str):
    """The launch file ``name`` next to this one, as a module (launch files are not a package)."""
    spec = importlib.util.spec_from_file_location(name.split(".")[0] + "_launch", Path(__file__).with_name(name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# the managed policy node and its launch arguments are defined once, there
policy_launch = _beside("policy_node.launch.py")


def generate_launch_description():
    arg = LaunchConfiguration
    args = policy_launch.policy_node_arguments(prompt_bags="['bags']", mode="lockstep", activate="true") + [
        DeclareLaunchArgument("suite", default_value=DEFAULT_SUITE),
        DeclareLaunchArgument("task", default_value="", description="LIBERO task ('' = the suite's first test task)"),
        DeclareLaunchArgument("init_state", default_value="0"),
        DeclareLaunchArgument("image_size", default_value="0",
                              description="camera resolution of the bridge (0 = the checkpoint's)"),
        DeclareLaunchArgument("render_detail", default_value=RENDER_DETAIL,
                              description="what the bridge's cameras draw: full or fast (same physics)"),
    ]
    bridge = Node(
        package="robossm_ros", executable="sim_bridge_node", name="sim_bridge_node", output="screen",
        parameters=[{
            "suite": arg("suite"), "task": arg("task"),
            "checkpoint": arg("checkpoint"),  # the bridge renders at the checkpoint's image size
            "init_state": ParameterValue(arg("init_state"), value_type=int),
            "image_size": ParameterValue(arg("image_size"), value_type=int),
            "render_detail": arg("render_detail"),
            "mode": arg("mode"), "auto_advance": True,
            # the bridge resets the policy before each episode's first observation (lockstep determinism)
            "policy_reset_service": f"/{policy_launch.POLICY_NODE_NAME}/reset",
        }],
    )
    return LaunchDescription([SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
                              *args, *policy_launch.managed_policy_node(), bridge])
