"""ros2 launch robossm_ros robossm_sim.launch.py checkpoint:=... prompt_bags:="['bags/...']"

The full loop on a ROS 2 machine that has ros2 launch: the LIBERO sim bridge as the robot and the
prompted policy node, talking over DDS. (Machines with only the PyPI wheels have no ros2 launch;
there robossm_ros.nodes.launcher and `robossm eval --over-ros` do the same.)

policy_node is a managed (lifecycle) node: this file starts it unconfigured (autostart false), asks for
configure at once, and activates it when configure has brought it to inactive (activate:=false leaves
that to you: `ros2 lifecycle set /policy_node activate`), as the ros2/demos lifecycle launch files do.

Keep DDS on this host: export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST before launching (a launch
file can set it for its children too, which this one does).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition


def generate_launch_description():
    arg = LaunchConfiguration
    args = [
        DeclareLaunchArgument("checkpoint", description="policy checkpoint (.safetensors or its directory)"),
        DeclareLaunchArgument("prompt_bags", default_value="['bags']",
                              description="YAML list of bag files, directories of bags or globs"),
        DeclareLaunchArgument("suite", default_value="libero_object"),
        DeclareLaunchArgument("task", default_value="", description="LIBERO task ('' = the suite's first test task)"),
        DeclareLaunchArgument("init_state", default_value="0"),
        DeclareLaunchArgument("mode", default_value="lockstep", description="lockstep or realtime"),
        DeclareLaunchArgument("image_size", default_value="64"),
        DeclareLaunchArgument("activate", default_value="true",
                              description="activate policy_node once configured (false: activate it yourself)"),
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([FindPackageShare("robossm_ros"), "config",
                                                                  "policy_node.yaml"])),
    ]
    policy = LifecycleNode(
        package="robossm_ros", executable="policy_node", name="policy_node", namespace="", output="screen",
        parameters=[arg("params_file"), {
            "checkpoint": arg("checkpoint"),
            "prompt_bags": ParameterValue(arg("prompt_bags"), value_type=None),
            "mode": arg("mode"),
            "autostart": False,  # the transitions below configure and activate it
        }],
    )
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(
        OnStateTransition(target_lifecycle_node=policy, start_state="configuring", goal_state="inactive",
                          entities=[LogInfo(msg="policy_node configured: activating it"),
                                    EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                                                transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(arg("activate")))
    bridge = Node(
        package="robossm_ros", executable="sim_bridge_node", name="sim_bridge_node", output="screen",
        parameters=[{
            "suite": arg("suite"), "task": arg("task"),
            "init_state": ParameterValue(arg("init_state"), value_type=int),
            "image_size": ParameterValue(arg("image_size"), value_type=int),
            "mode": arg("mode"), "auto_advance": True,
            # the bridge resets the policy before each episode's first observation (lockstep determinism)
            "policy_reset_service": "/policy_node/reset",
        }],
    )
    return LaunchDescription([SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
                              *args, activate, policy, configure, bridge])
