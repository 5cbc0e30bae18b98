# Example parameters of policy_node:
#   ros2 run robossm_ros policy_node --ros-args --params-file config/policy_node.yaml
# Topics are not parameters: remap them (e.g. -r camera/wrist/image_raw:=/hand/image_raw).
policy_node:
  ros__parameters:
    # RoboSSM or ICRT checkpoint (safetensors + JSON); the model type comes from the checkpoint.
    # Read-only: restart the node to change it.
    checkpoint: REPLACE/WITH/your_checkpoint.safetensors
    # The prompt: bag files, directories of bags or globs, read at start-up and prefilled once.
    # Set at run time to add demonstrations (a list extending this one prefills only the new bags):
    #   ros2 param set /policy_node prompt_bags "['bags/libero_object', 'more/*']"
    # An empty list (or leaving it out) starts without demonstrations (an MTL checkpoint takes none).
    prompt_bags: [REPLACE/WITH/a_directory_of_demo_bags]
    # realtime: a timer at control_rate_hz answers the freshest observation;
    # lockstep: answer each observation triple exactly once (with sim_bridge_node mode lockstep).
    mode: realtime
    control_rate_hz: 20.0  # in [1, 1000] Hz
    # Task instruction, for language-conditioned checkpoints only (`w/ lang`, MTL); empty = the one
    # recorded in the first prompt bag. Settable at run time (the prompt is prefilled again).
    instruction: ""
    # Test-time beta-scaling of the Longhorn step size, in (0, 1] (1 = as trained).
    gamma: 1.0
    # Torch device: cpu, cuda, cuda:N. Read-only.
    device: cpu
    # Torch intra-op threads (0 = torch's default). 1 keeps the step latency steady on small CPUs.
    # Read-only.
    torch_threads: 1
    # torch.compile the prefill scan (RoboSSM): 5-40 s of compilation on first use, then faster
    # prefill of long prompts. Read-only.
    compile: false
    # torch.compile the control step (the image encoder, and RoboSSM's Longhorn step), compiled at
    # start-up (~20-40 s) before the node answers: a steadier, faster step. Read-only.
    compile_step: false
    # No action is computed from an observation older than this (seconds, by header stamp).
    max_obs_age_s: 0.5
    # Cap on a live recording (~/start_recording .. ~/stop_recording), in control steps.
    record_max_steps: 5000
    # How often diagnostics are published (seconds, in [0.01, 3600]); settable at run time.
    diagnostics_period_s: 1.0
