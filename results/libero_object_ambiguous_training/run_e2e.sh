#!/usr/bin/env bash
# Second run (2026-12-20): is it the frozen encoder that misses the unseen objects by centimetres?
# The demonstrations of run.sh were lost with the machine (ROBOSSM_DATA does not survive a reset), so
# they were made again: 39 task-ambiguous tasks x 6 demos (5 for training, 1 held out, as in run.sh).
# RoboSSM only, seed 0, N_train 2, 2 torch threads:
#   phase 1 (frozen): camera CNNs frozen from the shipped 8-task checkpoint, from the feature cache,
#     80 epochs = 3,920 steps (21 min, nothing else running);
#   phase 2 (end to end): every weight of phase 1 (--init-from), the cameras train too, with the
#     training-only object-position loss (--aux-objects 0.1: every object's position from each frame, the
#     unseen tasks' targets included, which training scenes hold as distractors), lr 1e-4 -> 1e-5,
#     10 epochs = 490 steps (29 min; the first 10 min beside the phase-1 evaluation).
# A twin of phase 2 without --aux-objects is the same command without it (not run: no time left).
# The checkpoints are evaluated on the unseen tasks (results/libero_object_ambiguous_ntest_sweep/run.sh).
# Resumable: rerun continues each phase from its last epoch.
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
robossm demos generate --suite libero_object_ambiguous --split train --per-task 6 --out $D/demos --workers 2 --seed 0
TASKS=$(for d in $D/demos/libero_object_ambiguous/*/; do [ $(ls $d | grep -c demo_) -ge 6 ] && basename $d; done | tr '\n' ' ')
common="--bags $D/demos/libero_object_ambiguous --tasks $TASKS --model robossm --val-demos 1 --prompt-demos 2 \
  --seed 0 --cache-dir $D/runs/amb2_cache --threads 2"
robossm train $common --encoder frozen --encoder-from pretrained:robossm_libero_object --epochs 80 --lr 3e-4 \
  --out $D/runs/amb2_frozen
robossm train $common --encoder end_to_end --init-from $D/runs/amb2_frozen/last --epochs 10 --lr 1e-4 --lr-min 1e-5 \
  --aux-objects 0.1 --out $D/runs/amb2_e2e_aux
