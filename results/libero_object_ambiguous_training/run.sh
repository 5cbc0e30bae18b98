#!/usr/bin/env bash
# RoboSSM and ICRT side by side on the task-ambiguous training set: same bags, tasks, steps (6,110 = 130
# epochs x 47 batches of 4), seed 0, N_train 2, lr 3e-4 cosine, camera encoders frozen from each model's
# shipped 8-task checkpoint (feature cache, 4 augmented copies). Run at commit 758d134, one torch thread
# each, beside demo generation and tests on 2 cores (2026-12-16, ~1 h 45 min wall each; ICRT paused for
# 14 min of it). NUMBA_NUM_THREADS=1: one numba thread beside one torch thread (README, "Training that
# needs the prompt": on a busy 2-core host numba's default 2-thread pool slowed the RoboSSM step).
# Resumable: rerun continues from the last epoch.
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
# the 37 training tasks that had >= 6 demos at the time (ORANGE_JUICE ketchup had 2, salad dressing 0)
TASKS=$(for d in $D/demos/libero_object_ambiguous/*/; do [ $(ls $d | grep -c demo_) -ge 6 ] && basename $d; done | tr '\n' ' ')
train() {  # model, encoder-from
  NUMBA_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE robossm train --bags $D/demos/libero_object_ambiguous --tasks $TASKS --model $1 \
    --encoder frozen --encoder-from $2 --epochs 130 --lr 3e-4 --val-demos 1 --prompt-demos 2 --threads 1 \
    --seed 0 --cache-dir $D/runs/amb_cache_$1 --out $D/runs/amb_$1
}
train robossm pretrained:robossm_libero_object &
train icrt pretrained:icrt_libero_object &
wait
