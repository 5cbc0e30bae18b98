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

# ---- stage 4 (2026-12-23) ----------------------------------------------------------------------------------
# A fresh machine ($ROBOSSM_DATA empty): the data made again with the tolerant-close expert (closes at grip height
# within 12 mm sideways), 5 DART demos per training task (195 bags, 34 min, 5.8 demos/min, 2 workers) and the
# unseen tasks' prompt pool (8 clean demos each):
robossm demos generate --suite libero_object_ambiguous --split test --per-task 8 --scenes sampled --workers 2 \
  --render-detail fast --out $D/prompts --no-progress
robossm demos generate $dart --per-task 5
R=results/libero_object_dart_training
screen() {  # LABEL CHECKPOINT [EPISODES]: the unseen tasks at N_test = 4, 10 (or EPISODES) episodes per task, seed 0
  robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint "$1=$2" \
    --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes ${3:-10} --seeds 0 --workers 2 --threads 1 \
    --out results/libero_object_ambiguous_ntest_sweep
}
tune() {  # OUT INIT CACHE BAG_DIRS...: cameras frozen from the set encoder, the gripper label led by 2, 10 epochs
  local out=$1 init=$2 cache=$3; shift 3
  NUMBA_NUM_THREADS=2 robossm train --bags "$@" --suite libero_object_ambiguous --val-demos 1 --seed 0 \
    --cache-dir $cache --model robossm --prompt-demos 2 --encoder frozen --encoder-from $R/checkpoints/dart780_enc_set \
    --init-from $init --gripper-lead 2 --lr 1e-4 --epochs 10 --threads 2 --out $out
}
train_layouts() {  # MODEL OUT LR EPOCHS [INIT]: libero_object_layouts (shipped layouts + layouts), the same cameras and lead
  local init=${5:+--init-from $5}
  NUMBA_NUM_THREADS=2 robossm train --bags $BAGS $D/demos_dart/libero_object_layouts --suite libero_object_layouts \
    --val-demos 1 --seed 0 --cache-dir $D/runs/layouts_cache --model $1 --prompt-demos 2 --encoder frozen \
    --encoder-from $R/checkpoints/dart780_enc_set $init --gripper-lead 2 --lr $3 --epochs $4 --threads 2 --out $2
}
# stage 3's policy (checkpoints/, fp16) fine-tuned on them, the gripper label led by 2 steps, cameras frozen from
# the set encoder (390 steps, ~3.5 min, 2 threads; tol5_lead2_log.csv):
tune $D/runs/tol5_set_lead2 $R/checkpoints/dart780_set_robossm_last $D/runs/tol5_cache $BAGS
screen robossm_tol5_lead2 $D/runs/tol5_set_lead2/last
# one DAgger round: that policy drives in 2 sampled scenes per training task (prompt: 4 of the task's DART demos),
# the expert labels every state it visits (78 rollouts, ~27 min, 2 workers):
robossm dagger --checkpoint $D/runs/tol5_set_lead2/last --bags $BAGS --suite libero_object_ambiguous --per-task 2 \
  --prompt-demos 4 --workers 2 --threads 1 --out $D/dagger/r1
# fine-tuned on demos + rollouts (the rollouts are queries only; the lead applies to the demos; dagger1_log.csv):
tune $D/runs/dagger1 $D/runs/tol5_set_lead2/last $D/runs/dagger1_cache $BAGS $D/dagger/r1/libero_object_ambiguous
screen robossm_dagger1 $D/runs/dagger1/last
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
# DAgger round 2: the dagger1 policy drives 2 more scenes per task (1502-1503), each with one --freeze of 5-30
# steps, aggregated with round 1 (78 rollouts, 9 succeeded, ~22 min); then 780 steps on demos + 156 rollouts:
robossm dagger --checkpoint $D/runs/dagger1/last --bags $BAGS --suite libero_object_ambiguous --per-task 4 \
  --freeze 30 --prompt-demos 4 --workers 2 --threads 1 --out $D/dagger/r1
tune $D/runs/dagger2 $D/runs/dagger1/last $D/runs/dagger2_cache $BAGS $D/dagger/r1/libero_object_ambiguous
screen robossm_dagger2 $D/runs/dagger2/last
# ---- next (stage 5): the rounds again with the expert that carries a grasp the policy made (commit "a grasp
# already made ... is carried on"); round 1 into a new directory (the same scenes and prompts; the same states too
# where $D/runs/tol5_set_lead2 survives, since a rollout is deterministic: the fp16 copy in checkpoints/ drives
# nearby ones), then fine-tune from tol5_lead2 on demos + these rollouts:
robossm dagger --checkpoint $R/checkpoints/tol5_lead2 --bags $BAGS --suite libero_object_ambiguous --per-task 2 \
  --prompt-demos 4 --workers 2 --threads 1 --out $D/dagger/r1b
tune $D/runs/dagger1b $R/checkpoints/tol5_lead2 $D/runs/dagger1b_cache $BAGS $D/dagger/r1b/libero_object_ambiguous
screen robossm_dagger1b $D/runs/dagger1b/last
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
# the round made again with the fixed labels (r1b): 0/20 (11 near the target / 1 elsewhere / 8 never close;
# config_dagger1b.json). DAgger in training scenes does not carry over to the unseen ones.

# ---- stage 5 (2026-12-24): layouts - the same scenes with their items dealt to other places ----------------------
# Replaying one of the unseen task's own prompt demos open loop from the evaluation's init states succeeds
# 29 of 60 times (cream cheese 12/30, tomato sauce 17/30; replay_check.py, 3 prompt demos x init states 0-9): the
# prompt holds half a solution, and every policy so far scored 0-5 %. In the shipped scenes each item always
# stands in the same place, so a policy can learn where each item is and read only *which* from the prompt.
# libero_object_layouts adds 4 layouts of each scene (sim/scene_tasks.py): 156 more tasks, where the same item
# stands in different places and only the prompt says where. 4 DART demos per layout task (sampled scenes):
layouts=$(python -c "from robossm_ros.sim import suites; print(' '.join(t for t in suites.get_suite('libero_object_layouts').train if '_LAYOUT' in t))")
robossm demos generate --suite libero_object_layouts --split train --tasks $layouts --per-task 4 --scenes sampled \
  --workers 2 --action-noise 0.2 --noise-schedule uniform --hold-jitter 6 --render-detail fast --out $D/demos_dart \
  --no-progress
# (624 bags in 86 min, 7.2 demos/min; the expert succeeded 624 of 634 attempts.) tol5_lead2 fine-tuned on the
# shipped-layout DART bags + the layouts (195 tasks, 1 demo each held out), lr 3e-4, 10 epochs:
train_layouts robossm $D/runs/layouts1 3e-4 10 $R/checkpoints/tol5_lead2
screen robossm_layouts1 $D/runs/layouts1/last
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
# 11/20 at 10 episodes per task (cream cheese 3/10, tomato sauce 8/10, every first close at the target); the same
# command with --episodes 20 adds the next 10 init states of the same seeded order (the first 10 are kept):
screen robossm_layouts1 $D/runs/layouts1/last 20
# 18/40 (cream cheese 3/20, tomato sauce 15/20). The prompt swap on the 14 training-scene tasks of the earlier rows
# (8/14 right, 0/14 wrong; results/libero_object_prompt_swap, config_layouts1.json):
robossm eval --preset libero_object_prompt_swap --checkpoint robossm_layouts1=$D/runs/layouts1/last \
  --bags $D/demos_dart/libero_object_ambiguous --init-states 40-49 --episodes 1 --workers 2 --threads 1 \
  --tasks $(python -c "import json; print(' '.join(json.load(open('results/libero_object_prompt_swap/config_amb.json'))['tasks']))")
# ---- next (stage 6): ICRT trained the same way (no DART-trained ICRT exists yet: fresh, on the frozen set encoder,
# all 819 bags), RoboSSM longer (validation still falling at epoch 10), the winners shipped as pretrained (the main
# job), then the N_test sweep 1-32 on both. $D/runs/layouts1 lost: use
# $R/checkpoints/layouts1 (fp16) wherever $D/runs/layouts1/last appears.
# stage 6, first command: ICRT on the same data, cameras frozen from the same set encoder, from a fresh start
# (started at the end of 2026-12-24's session; the command resumes it):
train_layouts icrt $D/runs/icrt_layouts 3e-4 20
# (3,120 steps, validation 0.381 -> 0.148, icrt_layouts_log.csv.) Then, as RoboSSM's runs before layouts1 had ~1.8k
# more steps, 10 epochs more at lr 1e-4 (icrt_layouts2_log.csv: 0.158 -> 0.135; 4,680 steps in all, RoboSSM 4,926):
train_layouts icrt $D/runs/icrt_layouts2 1e-4 10 $D/runs/icrt_layouts/last
# ICRT on the unseen tasks at N_test = 4, 20 episodes per task (the same seeded init states as RoboSSM's), and its
# prompt swap (the same 14 tasks, init states and prompts):
screen icrt_layouts $D/runs/icrt_layouts2/last 20
robossm eval --preset libero_object_prompt_swap --checkpoint icrt_layouts=$D/runs/icrt_layouts2/last \
  --bags $D/demos_dart/libero_object_ambiguous --init-states 40-49 --episodes 1 --workers 2 --threads 1 \
  --tasks $(python -c "import json; print(' '.join(json.load(open('results/libero_object_prompt_swap/config_amb.json'))['tasks']))")
# RoboSSM the same way (layouts1 + 10 epochs at lr 1e-4), screened against layouts1 on the same 40 episodes:
train_layouts robossm $D/runs/layouts2 1e-4 10 $D/runs/layouts1/last
screen robossm_layouts2 $D/runs/layouts2/last 20
