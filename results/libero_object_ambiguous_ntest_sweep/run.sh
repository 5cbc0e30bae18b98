#!/usr/bin/env bash
# The unseen tasks (cream cheese, tomato sauce; their scenes never in training) with the task-ambiguous
# checkpoints (results/libero_object_ambiguous_training/run.sh). Resumable: a rerun skips episodes done.
# So far run: N_test = 4, 10 episodes per task, seed 0, and the shipped 8-task RoboSSM at N_test = 4,
# 5 episodes per task, for the first-grasp comparison. The full sweep is the same command with
# --prompt-demos 1,2,4,8,16,32 --episodes 20 (--seeds 0,1,2 where time allows).
set -euo pipefail
D=${ROBOSSM_DATA:-/root/robossm_data}
robossm demos generate --suite libero_object_ambiguous --split test --per-task 32 --scenes sampled \
  --out $D/prompts --workers 2 --seed 0
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm=$D/runs/amb_robossm/last \
  --checkpoint icrt=$D/runs/amb_icrt/last --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 \
  --episodes 10 --seeds 0 --workers 2 --threads 1 --out results/libero_object_ambiguous_ntest_sweep
robossm eval --preset libero_object_ambiguous_ntest_sweep \
  --checkpoint robossm_shipped8=pretrained:robossm_libero_object --bags $D/prompts/libero_object_ambiguous \
  --prompt-demos 4 --episodes 5 --seeds 0 --workers 2 --threads 1 --out results/libero_object_ambiguous_ntest_sweep
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
# offline: same-task vs other-task prompt on the unseen tasks' prompt pool
robossm eval --offline --suite libero_object_ambiguous --checkpoint robossm=$D/runs/amb_robossm/last \
  --checkpoint icrt=$D/runs/amb_icrt/last --bags $D/prompts/libero_object_ambiguous \
  --prompt-demos 1,2,4,8,16 --queries 4 --out results/libero_object_ambiguous_offline

# 2026-12-20: the second training run (results/libero_object_ambiguous_training/run_e2e.sh): the frozen
# phase and the end-to-end phase with the object-position loss, N_test = 4, 5 episodes per task, seed 0,
# prompt pool of 8 demos per unseen task (the pool of 32 above was lost with the machine; --per-task 32
# extends it). The two evaluations ran one after the other (config_amb2_frozen.json, config_amb2_e2e_aux.json).
robossm demos generate --suite libero_object_ambiguous --split test --per-task 8 --scenes sampled \
  --out $D/prompts --workers 2 --seed 0
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_amb2_frozen=$D/runs/amb2_frozen/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes 5 --seeds 0 --workers 1 --threads 1 \
  --out results/libero_object_ambiguous_ntest_sweep
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_amb2_e2e_aux=$D/runs/amb2_e2e_aux/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes 5 --seeds 0 --workers 2 --threads 1 \
  --out results/libero_object_ambiguous_ntest_sweep
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
robossm eval --offline --suite libero_object_ambiguous --checkpoint robossm_amb2_frozen=$D/runs/amb2_frozen/last \
  --checkpoint robossm_amb2_e2e_aux=$D/runs/amb2_e2e_aux/last --bags $D/prompts/libero_object_ambiguous \
  --prompt-demos 1,2,4 --queries 4 --threads 1 --out results/libero_object_ambiguous_offline/amb2

# 2026-12-22: the third attempt's first checkpoint (results/libero_object_dart_training/run.sh: DART demos, the
# encoder pre-trained on object positions), N_test = 4, 10 episodes per task, seed 0; config_dart.json.
robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_dart=$D/runs/dart_robossm/last \
  --bags $D/prompts/libero_object_ambiguous --prompt-demos 4 --episodes 10 --seeds 0 --workers 2 --threads 1 \
  --out results/libero_object_ambiguous_ntest_sweep
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep

# 2026-12-24: stage 6 (results/libero_object_dart_training/run.sh): the two shipped checkpoints (RoboSSM layouts2,
# ICRT icrt_layouts, at N_test = 4 with 20 episodes per task from the pool of 8) and the N_test sweep on both. The
# pool extended to 32 demos per unseen task (--per-task 32 adds demos 1008-1031 to the 8 there), then 10 episodes per
# task at each other N_test (config_sweep_n<N>.json); --episodes 20 extends each point with the next 10 init states.
# (The runs' weights are the shipped ones: without $D/runs, pretrained:robossm_libero_object and pretrained:icrt_libero_object
# give the same actions, but as new points of the results file.)
# 2026-12-24, third session: the machine was new, so $D was remade: the pool of 32 from scratch by the command below
# (64 demos in 203 s; the same names as the lost pool), and $D/runs/{layouts2,icrt_layouts2}/last from the shipped
# checkpoints with extra.shipped taken out of config.json, which gives back the digests the results record:
#   python -c 'import json,pathlib,shutil,sys; s,d=map(pathlib.Path,sys.argv[1:]); m=json.loads((s/"config.json").read_text()); m["extra"].pop("shipped"); d.mkdir(parents=True,exist_ok=True); (d/"config.json").write_text(json.dumps(m,indent=2)+"\n"); shutil.copy(s/"model.safetensors",d)' \
#     robossm_ros/pretrained/robossm_libero_object $D/runs/layouts2/last   (86beb689...; icrt_libero_object -> icrt_layouts2/last, 5514a3f5...)
# The loop below then resumed (N = 1 had 24 of its 40 episodes) and ran to the end in 36 min.
robossm demos generate --suite libero_object_ambiguous --split test --per-task 32 --scenes sampled \
  --out $D/prompts --workers 2 --seed 0
for n in 1 2 8 16 32; do
  robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint robossm_layouts2=$D/runs/layouts2/last \
    --checkpoint icrt_layouts=$D/runs/icrt_layouts2/last --bags $D/prompts/libero_object_ambiguous --prompt-demos $n \
    --episodes 10 --seeds 0 --workers 2 --threads 1 --out results/libero_object_ambiguous_ntest_sweep
done
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep

# ---- issue 30, stage 7 (2026-12-25): the paper's test-time knob on the shipped RoboSSM ------------------------------
# The unseen tasks' prompt pool made again on a fresh machine (32 clean demos per task, sampled scenes, fast revision 2;
# the same expert and seeds, so the same trajectories as the pool of the rows above). Each row: 10 episodes per task
# (the first 10 of the seeded init-state order, as the gamma = 1 rows' first halves), 2 workers, beside other jobs.
# Labels robossm_layouts2_g<G> (--gamma G) and robossm_layouts2_avg (--prompt-average: the prefill's beta scaled by
# N_train / N_test, the steps at gamma 1); each run's config is config_<label>_n<N>_screen.json / _ep10.json.
scr() {  # LABEL N EPISODES EXTRA...
  local label=$1 n=$2 eps=$3; shift 3
  robossm eval --preset libero_object_ambiguous_ntest_sweep --checkpoint "$label=pretrained:robossm_libero_object" \
    --bags $D/prompts/libero_object_ambiguous --prompt-demos $n --episodes $eps --seeds 0 --workers 2 --threads 1 \
    --out results/libero_object_ambiguous_ntest_sweep "$@"
}
robossm demos generate --suite libero_object_ambiguous --split test --per-task 32 --scenes sampled --workers 2 \
  --render-detail fast --out $D/prompts --seed 0 --no-progress
scr robossm_layouts2_avg 16,32 10 --prompt-average
for g in 0.75 0.5 0.25; do scr robossm_layouts2_g$g 8,16,32 10 --gamma $g; done
scr robossm_layouts2_g0.5 1,2,4 10 --gamma 0.5
# gamma 0.5 won: its points at N_test 4, 8, 16, 32 to 20 episodes per task (the next 10 init states of the same order;
# config_robossm_layouts2_g0.5_ep20.json); shipped as the checkpoint's extra.test_gamma
scr robossm_layouts2_g0.5 4,8,16,32 20 --gamma 0.5
robossm eval --grasp-report results/libero_object_ambiguous_ntest_sweep
