"""What a prompt holds: replay one prompt demo's recorded actions, open loop, from the evaluation's init states.

No policy: each episode plays the actions of one of the unseen task's prompt demos (sampled scenes, never an
evaluation scene) from a LIBERO init state, through the same EpisodeRunner evaluation uses, cameras off.
Objects barely move between a LIBERO-Object task's scenes, so a replayed demo often still picks and places.

    python results/libero_object_layouts/replay_check.py --bags $ROBOSSM_DATA/prompts/libero_object_ambiguous \
        --demos 3 --init-states 10 --json results/libero_object_layouts/replay_check.json
"""
import argparse
import json
from pathlib import Path

import numpy as np

from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.policy_io import clip_action
from robossm_ros.sim.episode_runner import EpisodeRunner
from robossm_ros.sim.libero_env import LiberoEnv

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--bags", type=Path, required=True, help="<suite dir>/<task>/demo_* prompt bags")
ap.add_argument("--suite", default="libero_object_ambiguous")
ap.add_argument("--demos", type=int, default=3, help="first N prompt demos of each task")
ap.add_argument("--init-states", type=int, default=10, help="LIBERO init states 0..N-1")
ap.add_argument("--json", type=Path)
args = ap.parse_args()

rows = []
for task_dir in sorted(p for p in args.bags.iterdir() if p.is_dir()):
    demos = sorted(task_dir.glob("demo_*"))[:args.demos]
    actions = {d.name: read_episode(d).actions for d in demos}
    with LiberoEnv(args.suite, task_dir.name, cameras=False) as env:
        for i in range(args.init_states):
            for name, acts in actions.items():
                runner = EpisodeRunner(env, suite=args.suite)
                runner.start(i)
                for a in acts:
                    if not runner.active:
                        break
                    runner.step(clip_action(np.asarray(a)))
                out = runner.outcome()
                rows.append({"task": task_dir.name, "init_state": i, "demo": name, "success": bool(out["success"]),
                             "steps": int(out["steps"])})
    wins = [r["success"] for r in rows if r["task"] == task_dir.name]
    print(f"{task_dir.name}: {sum(wins)}/{len(wins)}", flush=True)
print(f"all: {sum(r['success'] for r in rows)}/{len(rows)}")
if args.json:
    args.json.write_text(json.dumps(rows, indent=1) + "\n")
