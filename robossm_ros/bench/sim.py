"""``robossm bench sim``: what a simulator step costs under each render detail, and what the cameras see.

Speed rows ``{renderer, image_size, cameras, step_ms, render_ms, physics_ms, faces_drawn}``: one env per
(renderer, image size) of the same scene and init state, built side by side in this process and
measured in interleaved rounds (so a change of machine load hits every row alike): ``step_ms`` is
``LiberoEnv.step`` with both cameras, ``physics_ms`` the same step with rendering off, ``render_ms`` the
two cameras rendered alone. The actions are the scripted expert's for that init state (a real
episode's motion: the wrist camera looks at what a grasp looks at).

Fidelity row ``{pixel_mad, pixel_p99, frames, scenes, per_scene}``: the expert runs each scene once;
its states, every ``--every`` steps, are rendered by a ``full`` and a ``fast`` env of the same scene
(both cameras, 64 px), and the absolute differences of every channel of every pixel are pooled.
A side-by-side picture (full | fast | difference x8) of a few of those frames is written too.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from robossm_ros.sim.libero_env import LiberoEnv
from robossm_ros.sim.render_detail import RENDER_DETAILS

SPEED_SCENE = ("libero_object", "pick_up_the_cream_cheese_and_place_it_in_the_basket", 3)
FIDELITY_SCENES = (
    ("libero_object", "pick_up_the_cream_cheese_and_place_it_in_the_basket", 3),
    ("kitchen", "KITCHEN_SCENE1_open_the_top_drawer_of_the_cabinet", 0),
    ("living_room", "LIVING_ROOM_SCENE2_pick_up_the_milk_and_put_it_in_the_basket", 0),
    ("study", "STUDY_SCENE1_pick_up_the_book_and_place_it_in_the_front_compartment_of_the_caddy", 0),
)
CAMERAS = ("agentview", "wrist")


def expert_states(env: LiberoEnv, init_state: int, every: int) -> tuple[list[np.ndarray], np.ndarray]:
    """The simulator states every ``every`` steps of one expert attempt, and all its actions."""
    from robossm_ros.sim.experts import expert_for, run_expert  # deferred: the experts import mujoco

    rendering = env.rendering
    env.set_rendering(False)
    states: list[np.ndarray] = []

    def keep(obs, action):
        if env.t % every == 0:
            states.append(env.get_sim_state())

    rollout = run_expert(env, expert_for(env), init_state, np.random.default_rng(0), on_step=keep)
    env.set_rendering(rendering)
    return states, np.asarray(rollout.actions)


def _median_ms(samples: list[float]) -> float:
    return round(1000 * float(np.median(samples)), 2)


def speed_rows(sizes: list[int], steps: int, rounds: int, scene=SPEED_SCENE) -> list[dict]:
    suite, task, init = scene
    envs = {(d, s): LiberoEnv(suite, task, image_size=s, render_detail=d) for d in RENDER_DETAILS for s in sizes}
    actions = expert_states(next(iter(envs.values())), init, every=10**9)[1]
    times: dict = {k: {"step": [], "physics": [], "render": []} for k in envs}
    for key, env in envs.items():
        env.reset(init)
        env.step(actions[0])  # first render: lazy buffers
    t_of = {k: 0 for k in envs}
    for _ in range(rounds):
        for key, env in envs.items():
            for phase in ("step", "physics"):
                env.set_rendering(phase == "step")
                for _ in range(steps):
                    a = actions[t_of[key] % len(actions)]
                    t0 = time.perf_counter()
                    env.step(a)
                    times[key][phase].append(time.perf_counter() - t0)
                    t_of[key] += 1
            env.set_rendering(True)
            for _ in range(steps):
                t0 = time.perf_counter()
                env.observation()
                times[key]["render"].append(time.perf_counter() - t0)
    rows = []
    for (detail, size), env in envs.items():
        t = times[(detail, size)]
        rows.append({"renderer": detail, "image_size": size, "cameras": len(CAMERAS), "scene": f"{suite}/{task}",
                     "step_ms": _median_ms(t["step"]), "render_ms": _median_ms(t["render"]),
                     "physics_ms": _median_ms(t["physics"]), "faces_drawn": env.render_stats.faces_drawn})
        env.close()
    return rows


def fidelity(scenes=FIDELITY_SCENES, every: int = 6, picture: Path | None = None,
             picture_frames: int = 2) -> dict:
    """Pixel differences of ``fast`` against ``full`` on the same states (64 px, both cameras)."""
    diffs, per_scene, strips = [], [], []
    for suite, task, init in scenes:
        full = LiberoEnv(suite, task, render_detail="full")
        fast = LiberoEnv(suite, task, render_detail="fast")
        states, _ = expert_states(full, init, every)
        full.reset(init)
        fast.reset(init)
        scene_diffs = []
        for k, state in enumerate(states):
            a, b = full.set_sim_state(state), fast.set_sim_state(state)
            d = np.stack([np.abs(a[c].astype(np.int16) - b[c].astype(np.int16)) for c in CAMERAS])
            scene_diffs.append(d.astype(np.uint8))
            if picture is not None and k in np.linspace(len(states) // 4, len(states) - 1, picture_frames).astype(int):
                strips.append(np.concatenate([np.concatenate([a[c], b[c], np.clip(8 * d[j], 0, 255).astype(np.uint8)], axis=1)
                                              for j, c in enumerate(CAMERAS)], axis=1))
        sd = np.stack(scene_diffs)
        per_scene.append({"scene": f"{suite}/{task}", "init_state": init, "frames": len(states),
                          "pixel_mad": round(float(sd.mean()), 3),
                          "pixel_mad_by_camera": {c: round(float(sd[:, j].mean()), 3) for j, c in enumerate(CAMERAS)},
                          "faces_drawn": fast.render_stats.faces_drawn, "faces_full": full.render_stats.faces_drawn})
        diffs.append(sd)
        full.close()
        fast.close()
    all_d = np.concatenate(diffs)
    if picture is not None and strips:
        import imageio.v2 as imageio  # deferred: only when a picture is asked for

        picture.parent.mkdir(parents=True, exist_ok=True)
        imageio.imwrite(picture, np.concatenate(strips, axis=0).repeat(3, 0).repeat(3, 1))
    return {"pixel_mad": round(float(all_d.mean()), 3), "pixel_p99": float(np.percentile(all_d, 99)),
            "frames": int(all_d.shape[0]), "cameras": len(CAMERAS), "scenes": len(scenes), "per_scene": per_scene}


def run(sizes: list[int], steps: int = 10, rounds: int = 4, every: int = 6, json_path: str | None = None,
        picture: str | None = None, skip_fidelity: bool = False) -> dict:
    rows = speed_rows(sizes, steps, rounds)
    print(f"{'renderer':8s} {'px':>4s} {'cams':>4s} {'step ms':>8s} {'render ms':>9s} {'physics ms':>10s} {'faces':>8s}")
    for r in rows:
        print(f"{r['renderer']:8s} {r['image_size']:4d} {r['cameras']:4d} {r['step_ms']:8.1f} {r['render_ms']:9.1f} "
              f"{r['physics_ms']:10.1f} {r['faces_drawn']:8d}")
    for s in sizes:
        by = {r["renderer"]: r for r in rows if r["image_size"] == s}
        print(f"{s} px: a step with both cameras is {by['full']['step_ms'] / by['fast']['step_ms']:.2f}x faster under fast")
    out = {"speed": rows}
    if not skip_fidelity:
        fid = fidelity(every=every, picture=Path(picture) if picture else None)
        out["fidelity"] = fid
        print(f"fidelity, fast vs full: mean abs difference {fid['pixel_mad']:.3f} levels, p99 {fid['pixel_p99']:.0f}, "
              f"{fid['frames']} frames x {fid['cameras']} cameras from {fid['scenes']} scenes")
        for s in fid["per_scene"]:
            print(f"  {s['scene']}: {s['frames']} frames, mad {s['pixel_mad']:.3f} {s['pixel_mad_by_camera']}, "
                  f"faces {s['faces_full']} -> {s['faces_drawn']}")
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(out, indent=1))
    return out
