#!/usr/bin/env bash
# Offline: action error on held-out demos of the unseen tasks with a same-task vs the other unseen task's
# prompt, per N, with the task-ambiguous checkpoints (results/libero_object_ambiguous_training/run.sh).
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
robossm eval --offline --suite libero_object_ambiguous --checkpoint robossm=$D/runs/amb_robossm/last \
  --checkpoint icrt=$D/runs/amb_icrt/last --bags $D/prompts/libero_object_ambiguous \
  --prompt-demos 1,2,4,8,16 --queries 4 --out results/libero_object_ambiguous_offline
