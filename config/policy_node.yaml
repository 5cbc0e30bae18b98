# Example parameters of policy_node:
#   ros2 run robossm_ros policy_node --ros-args --params-file config/policy_node.yaml
# Topics are not parameters: remap them (e.g. -r camera/wrist/image_raw:=/hand/image_raw; with
# wrist.transport compressed: -r camera/wrist/image_raw/compressed:=/hand/image_raw/compressed).
# `policy_node --help` lists every parameter.
#
# policy_node is a managed (lifecycle) node. "Read by configure" parameters can be changed only while it
# is unconfigured (deactivate, cleanup, set, configure again); the others at any time.
policy_node:
  ros__parameters:
    # Walk through configure and activate at start-up (one command; a failed configure exits with code 2).
    # false: stay unconfigured until `ros2 lifecycle set /policy_node configure`, then `... activate`.
    autostart: true
    # RoboSSM or ICRT checkpoint: its directory (model.safetensors + config.json) or pretrained:NAME.
    # The model type and the image size come from the checkpoint. Read by configure.
    checkpoint: REPLACE/WITH/your_checkpoint_directory
    # The prompt: bag files, directories of bags or globs, read at start-up and prefilled once.
    # Set at run time to add demonstrations (a list extending this one prefills only the new bags):
    #   ros2 param set /policy_node prompt_bags "['bags/libero_object', 'more/*']"
    # An empty list (or leaving it out) starts without demonstrations (an MTL checkpoint takes none).
    prompt_bags: [REPLACE/WITH/a_directory_of_demo_bags]
    # realtime: a timer at control_rate_hz answers the freshest observation;
    # lockstep: answer each observation triple exactly once (with sim_bridge_node mode lockstep).
    mode: realtime  # read by configure
    # control_rate_hz (realtime, in [1, 1000] Hz) is not set here: its default is the wire contract's
    # control rate (msg_specs/topics.yaml). Add it to run at another rate.
    # Task instruction, for language-conditioned checkpoints only (`w/ lang`, MTL); empty = the one
    # recorded in the first prompt bag. Settable at run time (the prompt is prefilled again).
    instruction: ""
    # Test-time beta-scaling of the Longhorn step size, in (0, 1] (1 = as trained); 0 = the checkpoint's
    # own (its extra.test_gamma: the shipped RoboSSM's is 0.5, see the README; 1 where it records none).
    gamma: 0.0
    # Torch device: cpu, cuda, cuda:N. Read by configure.
    device: cpu
    # Torch intra-op threads (0 = torch's default). 1 keeps the step latency steady on small CPUs.
    # Read by configure.
    torch_threads: 1
    # torch.compile the prefill scan (RoboSSM): 5-40 s of compilation on first use, then faster
    # prefill of long prompts. Read by configure.
    compile: false
    # torch.compile the control step (the image encoder, and RoboSSM's Longhorn step), compiled at
    # configure (~20-40 s) before the node answers: a steadier, faster step. Read by configure.
    compile_step: false
    # No action is computed from an observation older than this (seconds, by header stamp).
    max_obs_age_s: 0.5
    # Cap on a live recording (~/start_recording .. ~/stop_recording), in control steps.
    record_max_steps: 5000
    # How often diagnostics are published (seconds, in [0.01, 3600]); settable at run time.
    diagnostics_period_s: 1.0
    # The robot's joint name for each of the checkpoint's 9 proprio joints, in the checkpoint's order
    # (7 arm joints, then 2 gripper fingers); joints not listed are ignored. A name missing from the list
    # fails configure naming it; a joint_states message lacking a listed joint is dropped naming it.
    # Read by configure.
    # proprio_joint_names is not set here: its default is the checkpoint's own names (the simulator's
    # robot0_joint1..7, robot0_finger_joint1..2). A Franka publishes other names; uncomment and edit:
    # proprio_joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5,
    #                       panda_joint6, panda_joint7, panda_finger_joint1, panda_finger_joint2]
    # Cameras (agentview = the scene camera, wrist = the hand camera), read by configure. Any size:
    # each frame is cropped to the checkpoint's aspect ratio and resized to its image size.
    agentview:
      # raw: sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8) on camera/agentview/image_raw;
      # compressed: sensor_msgs/CompressedImage (JPEG, PNG) on camera/agentview/image_raw/compressed.
      transport: raw
      # best_effort (sensor data QoS: matches every publisher) or reliable. With Fast DDS's default
      # transports, best-effort frames over 512 KB (raw 640x480 rgb8 and up) are lost between
      # processes: use reliable (the camera must publish reliably, as image_transport does by
      # default) or compressed.
      reliability: best_effort
      # [x, y, width, height] in source pixels; [0, 0, 0, 0] = the largest centred box with the
      # checkpoint's aspect ratio (e.g. [280, 0, 720, 720] of 1280x720 for a square checkpoint).
      crop_box: [0, 0, 0, 0]
      # area (default: the mean over each output pixel's footprint), bilinear, bicubic, lanczos, nearest.
      interpolation: area
    wrist:
      transport: raw
      reliability: best_effort
      crop_box: [0, 0, 0, 0]
      interpolation: area
