#!/usr/bin/env bash
# Frozen-encoder (feature cache) vs end-to-end training on the same data, steps and seed.
cd /work/main && source .ci/env.sh
export ROBOSSM_DATA=/root/robossm_data D=/root/robossm_data
TASKS=$(for d in $D/demos/libero_object_ambiguous/*/; do [ $(ls $d | grep -c demo_) -ge 6 ] && basename $d; done | head -10 | tr '\n' ' ')
echo "tasks: $TASKS"
COMMON="--bags $D/demos/libero_object_ambiguous --tasks $TASKS --model robossm --epochs 8 --lr 3e-4 --val-demos 1 --threads 2 --seed 0 --cache-dir $D/runs/cmp_cache/64px"
time robossm train $COMMON --out $D/runs/cmp_frozen --encoder frozen --encoder-from pretrained:robossm_libero_object
time robossm train $COMMON --out $D/runs/cmp_e2e
