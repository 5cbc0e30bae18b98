#!/usr/bin/env bash
# Pilot: RoboSSM on the task-ambiguous demos available so far, frozen encoder from the shipped checkpoint
cd /work/main && source .ci/env.sh
export ROBOSSM_DATA=/root/robossm_data D=/root/robossm_data
TASKS=$(for d in $D/demos/libero_object_ambiguous/*/; do [ $(ls $d | grep -c demo_) -ge 6 ] && basename $d; done | tr '\n' ' ')
echo "tasks: $(echo $TASKS | wc -w)"
time robossm train --bags $D/demos/libero_object_ambiguous --tasks $TASKS --model robossm --encoder frozen \
  --encoder-from pretrained:robossm_libero_object --epochs 36 --lr 3e-4 --val-demos 1 --threads 2 --seed 0 \
  --cache-dir $D/runs/pilot_cache/64px --out $D/runs/pilot_amb --no-progress 2>/dev/null || \
time robossm train --bags $D/demos/libero_object_ambiguous --tasks $TASKS --model robossm --encoder frozen \
  --encoder-from pretrained:robossm_libero_object --epochs 36 --lr 3e-4 --val-demos 1 --threads 2 --seed 0 \
  --cache-dir $D/runs/pilot_cache/64px --out $D/runs/pilot_amb
