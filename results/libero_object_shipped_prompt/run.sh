#!/usr/bin/env bash
# The main job's prompt (the 4 shipped cream-cheese bags, bags/libero_object) in process with the shipped RoboSSM:
# 20 episodes from the seeded LIBERO init states (0-3 excluded: the bags came from them), 1 worker, beside the
# N_test sweep. 4/20 (init states 4 and 5, the main job's, both fail); with the 8-demo prompt pool of sampled
# scenes the same checkpoint is 8/20 (results/libero_object_ambiguous_ntest_sweep, robossm_layouts2).
# (Run with --out /root/logs/shipped_bags_eval, as config.json records, and copied here.)
set -euo pipefail
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_layouts2_shippedbags=pretrained:robossm_libero_object \
  --bags bags/libero_object --tasks pick_up_the_cream_cheese_and_place_it_in_the_basket --prompt-demos 4 --episodes 20 \
  --seeds 0 --workers 1 --threads 1 --out results/libero_object_shipped_prompt
