# The wire contract of robossm_ros: topics, message types and fields. Code (bag reader/writer, nodes)
# and docs both read this file. Topic names are relative so namespaces and remapping work.
#
# Every type here is a standard ROS 2 message that a live node can publish without a rosidl build,
# except demo_info, which exists in bags only (custom .msg in this directory, registered with the
# rosbags typestore).
control_rate_hz: 20.0
topics:
  agentview_image:
    name: camera/agentview/image_raw
    type: sensor_msgs/msg/Image
    encoding: rgb8          # upright image (row 0 = top), H x W x 3 uint8, step = 3 * W
  wrist_image:
    name: camera/wrist/image_raw
    type: sensor_msgs/msg/Image
    encoding: rgb8
  joint_states:
    name: joint_states
    type: sensor_msgs/msg/JointState
    # position: 7 arm joint angles (rad) then 2 gripper finger positions (m), in this order
    joint_names: [robot0_joint1, robot0_joint2, robot0_joint3, robot0_joint4, robot0_joint5,
                  robot0_joint6, robot0_joint7, robot0_finger_joint1, robot0_finger_joint2]
  action:
    name: action
    # The 7-D action as a stamped, named vector: sensor_msgs/JointState with name = the action
    # names below and position = the values; velocity/effort empty. header.stamp is the stamp of
    # the observation the action answers.
    type: sensor_msgs/msg/JointState
    # OSC_POSE delta (position, axis-angle rotation) + gripper (-1 open, +1 close), each in [-1, 1]
    action_names: [dx, dy, dz, droll, dpitch, dyaw, gripper]
  demo_info:
    name: demo_info
    type: robossm_ros_msgs/msg/DemoInfo   # bags only, latched (TRANSIENT_LOCAL, depth 1)
    msg_file: DemoInfo.msg
  object_poses:
    # Training-only ground truth recorded by the simulator for auxiliary training signals; never a
    # policy input. Live nodes neither publish nor need it, and bags recorded elsewhere may lack it
    # (readers then give Episode.object_poses = None). One message per control step, header stamps
    # equal to that step's; one TransformStamped per object and fixture of the scene, in a fixed
    # (sorted) name order: header.frame_id = frame_id below, child_frame_id = the object name,
    # transform = the object's body pose in the world frame (translation m, rotation quaternion).
    name: object_poses
    type: tf2_msgs/msg/TFMessage
    frame_id: world
