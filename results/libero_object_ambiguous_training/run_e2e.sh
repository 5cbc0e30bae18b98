#!/usr/bin/env bash
# Second run (2026-12-20): is it the frozen encoder that misses the unseen objects by centimetres?
# The demonstrations of run.sh were lost with the machine (ROBOSSM_DATA does not survive a reset), so
# they were made again: 39 task-ambiguous tasks x 6 demos (5 for training, 1 held out, as in run.sh). RoboSSM only,
# seed 0, N_train 2, nothing else training:
#   phase 1 (frozen, 2 threads): camera CNNs frozen from the shipped 8-task checkpoint, feature cache;
#   phase 2 (end to end, from every weight of phase 1 via --init-from, lr 1e-4 -> 1e-5), two variants
#   side by side on 1 thread each: without and with the training-only object-position loss
#   (--aux-objects 0.1: every object's position from each frame, the unseen tasks' targets included,
#   which training scenes hold as distractors).
# The checkpoints are evaluated on the unseen tasks (results/libero_object_ambiguous_ntest_sweep/run.sh).
# Resumable: rerun continues each phase from its last epoch.
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
robossm demos generate --suite libero_object_ambiguous --split train --per-task 6 --out $D/demos --workers 2 --seed 0
TASKS=$(for d in $D/demos/libero_object_ambiguous/*/; do [ $(ls $d | grep -c demo_) -ge 6 ] && basename $d; done | tr '\n' ' ')
common="--bags $D/demos/libero_object_ambiguous --tasks $TASKS --model robossm --val-demos 1 --prompt-demos 2 \
  --seed 0 --cache-dir $D/runs/amb2_cache"
robossm train $common --threads 2 --encoder frozen --encoder-from pretrained:robossm_libero_object \
  --epochs ${EPOCHS_FROZEN:-80} --lr 3e-4 --out $D/runs/amb2_frozen
e2e() {  # out, extra flags
  NUMBA_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE robossm train $common --threads 1 --encoder end_to_end \
    --init-from $D/runs/amb2_frozen/last --epochs ${EPOCHS_E2E:-20} --lr 1e-4 --lr-min 1e-5 --out $1 "${@:2}"
}
e2e $D/runs/amb2_e2e &
e2e $D/runs/amb2_e2e_aux --aux-objects 0.1 &
wait
