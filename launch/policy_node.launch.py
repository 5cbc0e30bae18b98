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


def generate_launch_description():
    arg = LaunchConfiguration
    args = [
        DeclareLaunchArgument("checkpoint", description="policy checkpoint (.safetensors or its directory)"),
        DeclareLaunchArgument("prompt_bags", default_value="[]",
                              description="YAML list of demo bag files, directories or globs"),
        DeclareLaunchArgument("mode", default_value="realtime", description="realtime or lockstep"),
        DeclareLaunchArgument("agentview_topic", default_value="camera/agentview/image_raw",
                              description="the robot's scene camera (image_transport base topic)"),
        DeclareLaunchArgument("wrist_topic", default_value="camera/wrist/image_raw",
                              description="the robot's wrist camera (image_transport base topic)"),
        DeclareLaunchArgument("agentview_transport", default_value="raw", description="raw or compressed"),
        DeclareLaunchArgument("wrist_transport", default_value="raw", description="raw or compressed"),
        DeclareLaunchArgument("joint_states_topic", default_value="joint_states"),
        DeclareLaunchArgument("action_topic", default_value="action",
                              description="where the 7-D actions go (sensor_msgs/JointState dx..gripper)"),
        DeclareLaunchArgument("activate", default_value="false",
                              description="activate once configured (false: `ros2 lifecycle set /policy_node activate`)"),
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
            "agentview.transport": arg("agentview_transport"),
            "wrist.transport": arg("wrist_transport"),
            "autostart": False,  # the transitions below (and the operator) drive it
        }],
        remappings=[
            ("camera/agentview/image_raw", arg("agentview_topic")),
            ("camera/agentview/image_raw/compressed", [arg("agentview_topic"), "/compressed"]),
            ("camera/wrist/image_raw", arg("wrist_topic")),
            ("camera/wrist/image_raw/compressed", [arg("wrist_topic"), "/compressed"]),
            ("joint_states", arg("joint_states_topic")),
            ("action", arg("action_topic")),
        ],
    )
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate = RegisterEventHandler(
        OnStateTransition(target_lifecycle_node=policy, start_state="configuring", goal_state="inactive",
                          entities=[LogInfo(msg="policy_node configured: activating it"),
                                    EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(policy),
                                                                transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(arg("activate")))
    return LaunchDescription([SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
                              *args, activate, policy, configure])
