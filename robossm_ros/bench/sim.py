"""``robossm bench sim``: what a simulator step costs under each render detail, and what the cameras see.

Speed rows ``{renderer, rasterizer, image_size, cameras, step_ms, render_ms, physics_ms, faces_drawn}``: one
env per (rasteriser, renderer, image size) of the same scene and init state, each in its own process
(Mesa reads its rasteriser setting once per process: ``inline`` is the project's, ``threads`` Mesa's
default), measured in interleaved rounds (so a change of machine load hits every row alike):
``step_ms`` is ``LiberoEnv.step`` with both cameras, ``physics_ms`` the same step with rendering off,
``render_ms`` the two cameras rendered alone. The actions are the scripted expert's for that init state
(a real episode's motion: the wrist camera looks at what a grasp looks at).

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
from robossm_ros.sim.render_detail import RASTERIZER_THREADS, RENDER_DETAILS, RENDER_REVISION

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


RASTERIZERS = {"inline": RASTERIZER_THREADS, "threads": None}
"""The rasteriser settings the speed rows compare: ``inline`` (the project's, ``LP_NUM_THREADS=0``) and
``threads`` (Mesa's default: a worker thread per core, as LIBERO runs out of the box)."""


def serve_speed(detail: str, size: int, steps: int, scene=SPEED_SCENE) -> None:
    """One speed row's env in a child process: after ``ready``, each input line runs one round (``steps``
    timed steps with both cameras, ``steps`` with rendering off, ``steps`` renders alone) and prints
    its times as one JSON line; end of input ends it."""
    import sys

    suite, task, init = scene
    env = LiberoEnv(suite, task, image_size=size, render_detail=detail)
    actions = expert_states(env, init, every=10**9)[1]
    env.reset(init)
    env.step(actions[0])  # first render: lazy buffers
    t = 1
    print(json.dumps({"ready": True, "faces_drawn": env.render_stats.faces_drawn}), flush=True)
    for _ in sys.stdin:
        times: dict = {"step": [], "physics": [], "render": []}
        for phase in ("step", "physics"):
            env.set_rendering(phase == "step")
            for _ in range(steps):
                t0 = time.perf_counter()
                env.step(actions[t % len(actions)])
                times[phase].append(time.perf_counter() - t0)
                t += 1
        env.set_rendering(True)
        for _ in range(steps):
            t0 = time.perf_counter()
            env.observation()
            times["render"].append(time.perf_counter() - t0)
        print(json.dumps(times), flush=True)
    env.close()


def speed_rows(sizes: list[int], steps: int, rounds: int, scene=SPEED_SCENE) -> list[dict]:
    """One row per (rasteriser, renderer, image size), each env in its own process (Mesa reads its
    rasteriser setting once per process), measured in interleaved rounds so that a change of machine
    load hits every row alike."""
    import os
    import subprocess
    import sys

    keys = [(r, d, s) for r in RASTERIZERS for d in RENDER_DETAILS for s in sizes]
    procs, faces = {}, {}
    for key in keys:
        env = dict(os.environ)
        env.pop("LP_NUM_THREADS", None)
        if RASTERIZERS[key[0]] is not None:
            env["LP_NUM_THREADS"] = RASTERIZERS[key[0]]
        code = f"from robossm_ros.bench.sim import serve_speed; serve_speed({key[1]!r}, {key[2]}, {steps}, {scene!r})"
        procs[key] = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.DEVNULL, text=True, env=env)
    times: dict = {k: {"step": [], "physics": [], "render": []} for k in keys}
    try:
        for key, proc in procs.items():
            faces[key] = _reply(proc, key)["faces_drawn"]
        for _ in range(rounds):
            for key, proc in procs.items():
                proc.stdin.write("round\n")
                proc.stdin.flush()
                for phase, samples in _reply(proc, key).items():
                    times[key][phase] += samples
    finally:
        for proc in procs.values():
            proc.stdin.close()
        for proc in procs.values():
            proc.wait(timeout=60)
    suite, task, _ = scene
    return [{"renderer": d, "render_revision": RENDER_REVISION[d], "rasterizer": r, "image_size": s,
             "cameras": len(CAMERAS), "scene": f"{suite}/{task}",
             "step_ms": _median_ms(times[(r, d, s)]["step"]), "render_ms": _median_ms(times[(r, d, s)]["render"]),
             "physics_ms": _median_ms(times[(r, d, s)]["physics"]), "faces_drawn": faces[(r, d, s)]}
            for r, d, s in keys]


def _reply(proc, key) -> dict:
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"bench sim: the {key[1]} {key[2]} px env ({key[0]} rasteriser) exited "
                           f"(exit status {proc.wait()}); run `robossm demos generate` for that scene to see why")
    return json.loads(line)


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
    return {"render_revision": {d: RENDER_REVISION[d] for d in RENDER_DETAILS},
            "pixel_mad": round(float(all_d.mean()), 3), "pixel_p99": float(np.percentile(all_d, 99)),
            "frames": int(all_d.shape[0]), "cameras": len(CAMERAS), "scenes": len(scenes), "per_scene": per_scene}


def run(sizes: list[int], steps: int = 10, rounds: int = 4, every: int = 6, json_path: str | None = None,
        picture: str | None = None, skip_fidelity: bool = False) -> dict:
    rows = speed_rows(sizes, steps, rounds)
    print(f"{'renderer':8s} {'raster':7s} {'px':>4s} {'cams':>4s} {'step ms':>8s} {'render ms':>9s} {'physics ms':>10s} "
          f"{'faces':>8s}")
    for r in rows:
        print(f"{r['renderer']:8s} {r['rasterizer']:7s} {r['image_size']:4d} {r['cameras']:4d} {r['step_ms']:8.1f} "
              f"{r['render_ms']:9.1f} {r['physics_ms']:10.1f} {r['faces_drawn']:8d}")
    by = {(r["rasterizer"], r["renderer"], r["image_size"]): r["step_ms"] for r in rows}
    for s in sizes:
        for ras in RASTERIZERS:
            print(f"{s} px, {ras} rasteriser: a step with both cameras is "
                  f"{by[(ras, 'full', s)] / by[(ras, 'fast', s)]:.2f}x faster under fast")
        print(f"{s} px: the project's default (fast, inline) is {by[('threads', 'full', s)] / by[('inline', 'fast', s)]:.2f}x "
              f"faster than LIBERO as shipped (full, threads)")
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
