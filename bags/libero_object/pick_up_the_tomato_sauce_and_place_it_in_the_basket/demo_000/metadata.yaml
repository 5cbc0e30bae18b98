rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    robossm_ros.crc32: '{"/demo_info": "b237150d", "/camera/agentview/image_raw":
      "e0e87a9f", "/camera/wrist/image_raw": "2657a59a", "/joint_states": "6577af6d",
      "/action": "62a9d4b0", "/object_poses": "e5860db9"}'
    robossm_ros.format: demo-bag-1
    robossm_ros.generation: '{"action_noise_max": 0.0, "action_noise_sigma": 0.0,
      "expert_seed": 0, "hold_jitter": 0, "noise_dims": 6, "noise_schedule": "constant",
      "render_revision": 2}'
    robossm_ros.render_detail: fast
  duration:
    nanoseconds: 6250000000
  files:
  - duration:
      nanoseconds: 6250000000
    message_count: 631
    path: demo_000.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 631
  relative_file_paths:
  - demo_000.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /demo_info
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 1
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: robossm_ros_msgs/msg/DemoInfo
      type_description_hash: 
        RIHS01_c1ab38401e37859bd2d2dd54634838278d12707927c57ebc6150f45f9c8e15a5
  - message_count: 126
    topic_metadata:
      name: /camera/agentview/image_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 126
    topic_metadata:
      name: /camera/wrist/image_raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Image
      type_description_hash: 
        RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
  - message_count: 126
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 126
    topic_metadata:
      name: /action
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 126
    topic_metadata:
      name: /object_poses
      offered_qos_profiles: []
      serialization_format: cdr
      type: tf2_msgs/msg/TFMessage
      type_description_hash: 
        RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087
  version: 9
