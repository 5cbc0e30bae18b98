#!/usr/bin/env bash
# Issue 19, stage 2 (2026-12-21/22): the first policy trained on DART demonstrations, with camera encoders
# pre-trained on object positions. Every command resumes where it stopped (a finished one is a no-op).
#   data: the 39 libero_object_ambiguous training tasks, DART demos (results/libero_object_dart_demos):
#     491 bags here (17 tasks x 20, 8 x 10, 14 x 5-6: the three generate calls below, in this order); 1 per
#     task held out; the unseen tasks' prompt pool: 8 clean demos per task, sampled scenes;
#   encoder stage: both camera CNNs + proprio/fuse MLPs regress every object's world position from single
#     frames; the paper's CNN and a variant with 32 spatial-softmax keypoints ran side by side (1 thread each);
#   policy stage: RoboSSM, cameras frozen from the encoder stage (feature cache), N_train 2, 2 threads alone;
#   screen: the unseen tasks at N_test = 4, 10 episodes per task, seed 0, and the grasp report.
# Stage checkpoints (weights in float16) are in checkpoints/; logs and resolved configs beside this file.
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
dart="--suite libero_object_ambiguous --split train --scenes sampled --workers 2 --action-noise 0.2 \
  --noise-schedule uniform --hold-jitter 6 --render-detail fast --out $D/demos_dart --no-progress"
robossm demos generate $dart --per-task 20   # stopped at 17 complete tasks (session end)
robossm demos generate $dart --per-task 10   # stopped at 25 tasks with >= 10
robossm demos generate $dart --per-task 5
robossm demos generate --suite libero_object_ambiguous --split test --per-task 8 --scenes sampled --workers 2 \
  --render-detail fast --out $D/prompts --no-progress
BAGS=$D/demos_dart/libero_object_ambiguous
common="--bags $BAGS --suite libero_object_ambiguous --val-demos 1 --seed 0 --cache-dir $D/runs/dart_cache"
robossm train --stage encoder $common --out $D/runs/dart_enc --epochs 3 --batch-size 256 --lr 1e-3 --threads 1
robossm train --stage encoder $common --out $D/runs/dart_enc_kp32 --keypoints 32 --epochs 3 --batch-size 256 \
  --lr 1e-3 --threads 1
NUMBA_NUM_THREADS=2 robossm train $common --model robossm --prompt-demos 2 --encoder frozen \
  --encoder-from $D/runs/dart_enc/last --lr 3e-4 --epochs 25 --threads 2 --out $D/runs/dart_robossm
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_dart=$D/runs/dart_robossm/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes 10 --seeds 0 --workers 2 --threads 1 \
  --out results/libero_object_ambiguous_ntest_sweep
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
# The pilot that chose the settings (8 tasks of two scenes, 200 steps of 128 frames, 1 thread; pilot_*_log.csv):
#   robossm train --stage encoder --bags <the 9 task dirs of the alphabet-soup and bbq scenes> --epochs 1 \
#     --max-batches 200 --batch-size 128 --lr 1e-3 --val-demos 2 --threads 1 [--keypoints 32 | --encoder frozen \
#     --encoder-from pretrained:robossm_libero_object]
# The probe of the shipped camera CNNs on the same frames (probe_shipped_log.csv):
robossm train --stage encoder $common --out $D/runs/dart_probe --epochs 3 --batch-size 256 --lr 1e-3 --threads 2 \
  --encoder frozen --encoder-from pretrained:robossm_libero_object
# Offline screen on the unseen tasks' prompt pool (results/libero_object_ambiguous_offline/dart/):
robossm eval --offline --suite libero_object_ambiguous --checkpoint robossm_dart=$D/runs/dart_robossm/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 1,2,4 --queries 4 --threads 1 \
  --out results/libero_object_ambiguous_offline/dart

# ---- stage 3 (2026-12-22, second session) ------------------------------------------------------------------
# The set topped up to 20 demos for each of the 39 tasks (780 bags): the first generate call above, resumed.
# RoboSSM warm-started from dart_robossm on all 780 bags, the same encoder, 20 epochs = 3,720 steps (~45 min,
# 2 threads; robossm780_log.csv, robossm780_config.json):
NUMBA_NUM_THREADS=2 robossm train $common --model robossm --prompt-demos 2 --encoder frozen \
  --encoder-from $D/runs/dart_enc/last --init-from $D/runs/dart_robossm/last --lr 3e-4 --epochs 20 --threads 2 \
  --out $D/runs/dart780_robossm
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_dart780=$D/runs/dart780_robossm/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes 10 --seeds 0 --workers 2 --threads 1 \
  --out results/libero_object_ambiguous_ntest_sweep
robossm eval --offline --suite libero_object_ambiguous --checkpoint robossm_dart780=$D/runs/dart780_robossm/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 1,2,4 --queries 4 --threads 1 \
  --out results/libero_object_ambiguous_offline/dart780
# The identity-free encoder: the objects' positions as an unordered set, matched one to one (--object-targets set;
# 3 epochs = 1,389 steps, ~8 min, 2 threads; encoder780_set_log.csv; fp16 weights in checkpoints/dart780_enc_set):
robossm train --stage encoder --object-targets set $common --out $D/runs/dart780_enc_set --epochs 3 \
  --batch-size 256 --lr 1e-3 --threads 2
# RoboSSM from a fresh initialisation on those cameras (in progress at the stop; the command resumes it;
# --encoder-from results/libero_object_dart_training/checkpoints/dart780_enc_set if $D/runs was lost):
NUMBA_NUM_THREADS=2 robossm train $common --model robossm --prompt-demos 2 --encoder frozen \
  --encoder-from $D/runs/dart780_enc_set/last --lr 3e-4 --epochs 20 --threads 2 --out $D/runs/dart780_set_robossm
# then its screen (label robossm_dart780_set), as for robossm_dart780 above.
