"""ros2 launch robossm_ros policy_node.launch.py checkpoint:=CKPT prompt_bags:="['demos/']" \
       agentview_topic:=/front_camera/color/image_raw wrist_topic:=/wrist_camera/image_raw \
       wrist_transport:=compressed joint_states_topic:=/joint_states action_topic:=/policy/action

policy_node serving a real robot: its topics remapped to the robot's, as a managed (lifecycle) node. It
is configured at once (checkpoint loaded, prompt prefilled: no motion) and, with activate:=true, activated
when configure brought it to inactive; the default activate:=false waits for the operator:

    ros2 lifecycle set /policy_node activate      # actions start
    ros2 lifecycle set /policy_node deactivate    # actions stop at once; the prompt state is kept

A camera topic is the base name an image_transport publisher uses: with <camera>_transport:=compressed
the node reads <topic>/compressed (sensor_msgs/CompressedImage, JPEG or PNG). Every frame is centre-cropped
to the checkpoint's aspect ratio and resized to its image size; set crop boxes, interpolation, QoS
reliability and the joint-name mapping (proprio_joint_names) in params_file (see config/policy_node.yaml).

DDS stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set below); export
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET yourself, and drop that line, when the robot is another machine.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition


POLICY_NODE_NAME = "policy_node"


def policy_node_arguments(prompt_bags: str, mode: str, activate: str) -> list:
    """The launch arguments of the managed policy node (robossm_sim.launch.py declares them too), with
    the defaults of the launch file that declares them."""
    return [
        DeclareLaunchArgument("checkpoint",
                              description="policy checkpoint directory (model.safetensors + config.json) or "
                                          "pretrained:NAME"),
        DeclareLaunchArgument("prompt_bags", default_value=prompt_bags,
                              description="YAML list of bag files, directories of bags or globs"),
        DeclareLaunchArgument("mode", default_value=mode, description="realtime or lockstep"),
        DeclareLaunchArgument("activate", default_value=activate,
                              description="activate once configured (false: `ros2 lifecycle set /policy_node activate`)"),
        DeclareLaunchArgument("params_file",
                              default_value=PathJoinSubstitution([FindPackageShare("robossm_ros"), "config",
                                                                  "policy_node.yaml"])),
    ]


def managed_policy_node(parameters: dict | None = None, remappings: list | None = None) -> list:
    """policy_node as a lifecycle node and the events that drive it (robossm_sim.launch.py uses it too).

    The node starts unconfigured (autostart false), is asked to configure at once and, with the launch
    argument ``activate`` true, activated when configure has brought it to inactive, as the ros2/demos
    lifecycle launch files do. It reads the launch arguments of :func:`policy_node_arguments`.

    Args:
        parameters: node parameters besides checkpoint, prompt_bags and mode.
        remappings: (topic the node uses, topic to use instead) pairs.

    Returns:
        [the activate handler, the node, the configure event], in launch order.
    """
    arg = LaunchConfiguration
    policy = LifecycleNode(
        package="robossm_ros", executable="policy_node", name=POLICY_NODE_NAME, namespace="", output="screen",
        parameters=[arg("params_file"), {
            "checkpoint": arg("checkpoint"),
            "prompt_bags": ParameterValue(arg("prompt_bags"), value_type=None),
            "mode": arg("mode"),
            **(parameters or {}),
            "autostart": False,  # the transitions below (and the operator) drive it
        }],
        remappings=list(remappings or []),
    )
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(
        OnStateTransition(target_lifecycle_node=policy, start_state="configuring", goal_state="inactive",
                          entities=[LogInfo(msg="policy_node configured: activating it"),
                                    EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                                                transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(arg("activate")))
    return [activate, policy, configure]


def generate_launch_description():
    arg = LaunchConfiguration
    args = policy_node_arguments(prompt_bags="[]", mode="realtime", activate="false") + [
        DeclareLaunchArgument("agentview_topic", default_value="camera/agentview/image_raw",
                              description="the robot's scene camera (image_transport base topic)"),
        DeclareLaunchArgument("wrist_topic", default_value="camera/wrist/image_raw",
                              description="the robot's wrist camera (image_transport base topic)"),
        DeclareLaunchArgument("agentview_transport", default_value="raw", description="raw or compressed"),
        DeclareLaunchArgument("wrist_transport", default_value="raw", description="raw or compressed"),
        DeclareLaunchArgument("joint_states_topic", default_value="joint_states"),
        DeclareLaunchArgument("action_topic", default_value="action",
                              description="where the 7-D actions go (sensor_msgs/JointState dx..gripper)"),
    ]
    policy = managed_policy_node(
        parameters={"agentview.transport": arg("agentview_transport"), "wrist.transport": arg("wrist_transport")},
        remappings=[
            ("camera/agentview/image_raw", arg("agentview_topic")),
            ("camera/agentview/image_raw/compressed", [arg("agentview_topic"), "/compressed"]),
            ("camera/wrist/image_raw", arg("wrist_topic")),
            ("camera/wrist/image_raw/compressed", [arg("wrist_topic"), "/compressed"]),
            ("joint_states", arg("joint_states_topic")),
            ("action", arg("action_topic")),
        ],
    )
    return LaunchDescription([SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
                              *args, *policy])
