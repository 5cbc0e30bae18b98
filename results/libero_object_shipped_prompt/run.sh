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
# 2026-12-25 (issue 30 item 3): the shipped bags made again with today's generator (the expert, renderer fast revision 2
# and seed of the evaluation's prompt pool; LIBERO init states 0-3 as before, so the main job's command and init
# states 4-5 are unchanged; shipped_bags_generation.json is its --json), then the same 20 episodes (2 workers, beside
# other jobs; config_shippedbags2.json): 3/20 (init states 35, 47 and 15; 4 and 5 fail again), against 4/20 with the
# old bags: within one episode's noise; every first close at the target (grasp.csv).
robossm demos generate --suite libero_object --split test --per-task 4 --seed 0 --workers 2 --render-detail fast \
  --out /root/robossm_data/shipped_bags_new --no-progress --json /root/robossm_data/shipped_gen.json
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_layouts2_shippedbags2=pretrained:robossm_libero_object \
  --bags /root/robossm_data/shipped_bags_new/libero_object --tasks pick_up_the_cream_cheese_and_place_it_in_the_basket \
  --prompt-demos 4 --episodes 20 --seeds 0 --workers 2 --threads 1 --out /root/logs/shipped_bags2_eval
# the same bags and episodes at gamma 0.5, the test gamma the shipped checkpoint now records (config_shippedbags2_g0.5.json):
# 15/20 (init state 4, the main job's first, succeeds; 5, 9, 10, 16, 33 fail)
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_layouts2_shippedbags2_g0.5=pretrained:robossm_libero_object \
  --bags bags/libero_object --tasks pick_up_the_cream_cheese_and_place_it_in_the_basket --prompt-demos 4 --episodes 20 \
  --seeds 0 --workers 2 --threads 1 --gamma 0.5 --out /root/logs/shipped_bags2_g05_eval
