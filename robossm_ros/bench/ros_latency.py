"""``robossm bench ros``: the serving figures, measured: prefill time, latency over DDS, camera conversion.

1. Prompt prefill time for 1 to 32 demonstration bags (in process: reading the bags, then
   ``policy.prefill``; median of ``--repeat`` runs after one warm-up call).
2. Observation-to-action latency over DDS (p50 / p99 / max) and the achieved control rate, against
   a real ``policy_node`` process (lockstep: event-driven answers; realtime: its control-rate timer), over
   a long run (``--duration``); the node's step against the same ``policy.step`` in process, and the
   overhead: obs -> action minus the node's step, p50 and p99 (:func:`node_overhead`).
3. With ``--camera 1280x720``: the same with a robot's cameras, the demo frames upscaled into
   1280x720 pictures sent as raw bgr8 or rgba8 and/or JPEG or PNG (``--camera-formats``, one run each),
   so the node's crop/resize (and decode) is part of every observation; plus the per-frame conversion
   cost in process (median and p99 of ``--conversion-frames`` frames) and as the node's diagnostics
   report it. ``--camera-setup agentview=640x480:rgba8 wrist=800x600:png`` gives each camera its own
   size and format (one run), and ``--joint-layout robot`` sends the joint states as a robot does (the
   contract's joints reordered, 4 extra ones): together, a robot-style client.

This module stays ROS-free at import (``robossm bench`` registers it); the DDS side is the harness's
probe, robossm_ros.ros.latency_probe, imported when the latency part runs.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from robossm_ros.data.contract import load_contract
import numpy as np
import torch

from robossm_ros.data.bag_discovery import find_bags, read_episodes
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.policy_io import policy_obs
from robossm_ros.models.checkpoint import checkpoint_image_size, load_policy, resolve_checkpoint
from robossm_ros.nodes.camera import CameraFit
from robossm_ros.nodes.sync import STATS_WINDOW
from robossm_ros.ros.camera_spec import CAMERA_FORMATS, JOINT_LAYOUTS, RAW_FORMATS
from robossm_ros.ros.launcher import Launcher


def register(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``robossm bench ros`` to ``parser`` and set ``func=run``."""
    parser.add_argument("--checkpoint", required=True, help="policy checkpoint directory (or pretrained:NAME)")
    parser.add_argument("--bags", nargs="+", required=True, metavar="PATH",
                        help="demo bags (files, directories, globs); cycled if fewer than the largest count")
    parser.add_argument("--prefill-counts", type=int, nargs="*", default=[1, 2, 4, 8, 16, 32],
                        help="prompt sizes (demos) to time prefill for; none to skip")
    parser.add_argument("--repeat", type=int, default=3, help="prefill runs per size (median reported)")
    parser.add_argument("--prompt-demos", type=int, default=4, help="prompt of the node in the latency runs")
    parser.add_argument("--modes", nargs="*", choices=("lockstep", "realtime"), default=["lockstep", "realtime"],
                        help="policy_node modes to measure latency in; none to skip")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds measured per mode")
    parser.add_argument("--rate", type=float, default=load_contract().control_rate_hz,
                        help="observation rate (Hz) of the probe (default: the control rate)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for the in-process prefill (default 1, as policy_node's torch_threads)")
    parser.add_argument("--compile", action="store_true",
                        help="torch.compile the prefill scan (the warm-up call then includes compilation)")
    parser.add_argument("--compile-step", action="store_true",
                        help="policy_node compile_step: torch.compile its control step (compiled at start-up)")
    parser.add_argument("--camera", default=None, metavar="WxH",
                        help="publish robot-sized camera frames (e.g. 1280x720) instead of the checkpoint's size")
    parser.add_argument("--camera-formats", nargs="+", choices=CAMERA_FORMATS, default=["bgr8", "jpeg"],
                        help="with --camera: raw bgr8/rgba8 Image (reliable QoS) and/or JPEG/PNG CompressedImage "
                             "(best effort), one run each")
    parser.add_argument("--camera-setup", nargs=2, default=None, metavar="CAM=WxH:FORMAT",
                        help="instead of --camera: each camera its own size and format, one run, e.g. "
                             "agentview=640x480:rgba8 wrist=800x600:png")
    parser.add_argument("--joint-layout", choices=JOINT_LAYOUTS, default="contract",
                        help="joint states as the contract names them, or as a robot's (contract joints "
                             "reordered, 4 extra joints the node must ignore)")
    parser.add_argument("--fastdds-profile", default=None, metavar="XML",
                        help="FASTDDS_DEFAULT_PROFILES_FILE for the node and the probe (e.g. "
                             "config/fastdds_large_frames.xml); raw --camera frames then go best effort, "
                             "otherwise reliable (Fast DDS's default transports lose best-effort frames over 512 KB)")
    parser.add_argument("--conversion-frames", type=int, default=200,
                        help="with --camera: frames timed for the in-process conversion cost")
    parser.add_argument("--install", default=None, help="colcon install base (default: $ROBOSSM_INSTALL or ./install)")
    parser.add_argument("--json", "--out", dest="json", default=None, metavar="PATH",
                        help="write the figures as JSON here too, as the other benches' --json (--out: its old name)")
    parser.set_defaults(func=run)


def bench_prefill(checkpoint: str, bags: list[str], counts: list[int], repeat: int, device: str,
                  compile: bool = False, threads: int = 1) -> dict:
    """Prefill seconds per prompt size (and bag read seconds)."""
    if threads > 0:
        torch.set_num_threads(threads)
    policy = load_policy(checkpoint, device=device)
    if compile:
        policy.set_runtime(compile=True)
    paths = [str(p) for p in find_bags(bags)]
    rows = []
    t0 = time.perf_counter()
    policy.prefill(list(read_episodes(paths[:1])), gamma=1.0)  # warm-up (compilation, allocator)
    warmup_s = time.perf_counter() - t0
    for n in counts:
        sel = [paths[i % len(paths)] for i in range(n)]
        t0 = time.perf_counter()
        eps = list(read_episodes(sorted(set(sel))))
        read_s = time.perf_counter() - t0
        by_path = dict(zip(sorted(set(sel)), eps))
        prompt = [by_path[p] for p in sel]
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            policy.prefill(prompt, gamma=1.0)
            times.append(time.perf_counter() - t0)
        rows.append({"demos": n, "steps": sum(len(e) for e in prompt), "read_s": round(read_s, 3),
                     "prefill_s": round(statistics.median(times), 3), "distinct_bags": len(by_path)})
    return {"warmup_s": round(warmup_s, 3), "torch_threads": torch.get_num_threads(), "compile": compile,
            "rows": rows}


PACED_STEPS = 400
"""Paced in-process steps behind ``in_process_paced_step_ms_p50`` (20 s at 20 Hz), the figure the node's step
is compared with: three medians of 100 steps spread over 1.75-2.17 ms here, of 400 over 1.89-2.15 ms."""


def in_process_step_ms(checkpoint: str, paths: list[str], prompt_demos: int, steps: int = 200,
                       compile_step: bool = False, period_s: float = 0.0) -> float:
    """Median ``policy.step`` time in this process (1 thread, as the node): what the node's own step
    latency is compared with.

    ``period_s`` paces the steps as a control loop does (one step per period, the process idle in
    between); 0 steps back to back. On a loaded machine paced steps are slower: while the process sleeps,
    other processes run on its core and the step starts with cold caches.
    """
    torch.set_num_threads(1)
    policy = load_policy(checkpoint)
    if compile_step:
        policy.set_runtime(compile_step=True)
    eps = [read_episode(p) for p in paths[:prompt_demos]]
    state = policy.prefill(eps)
    ep = eps[0]
    policy.warm_up_step(state)
    times = []
    next_tick = time.perf_counter()
    for t in range(steps):
        k = t % len(ep)
        obs = policy_obs({"agentview": ep.agentview[k], "wrist": ep.wrist[k], "joint_pos": ep.joint_pos[k],
                          "gripper": ep.gripper[k]})
        if period_s > 0:
            next_tick += period_s
            time.sleep(max(0.0, next_tick - time.perf_counter()))
        t0 = time.perf_counter()
        _, state = policy.step(obs, state)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


MAX_CAMERA_SIDE = 8192


def parse_camera(text: str, option: str = "--camera") -> tuple[int, int]:
    """"1280x720" (W x H) -> (H, W)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{option} must be WxH, e.g. 1280x720, got {text!r}") from None
    if not (1 <= w <= MAX_CAMERA_SIDE and 1 <= h <= MAX_CAMERA_SIDE):
        raise ValueError(f"{option} must be 1..{MAX_CAMERA_SIDE} pixels a side, got {text!r}")
    return h, w


def parse_camera_setup(items: list[str]) -> dict[str, tuple[tuple[int, int], str]]:
    """["agentview=640x480:rgba8", "wrist=800x600:png"] -> {camera: ((H, W), format)}, both cameras once."""
    out: dict[str, tuple[tuple[int, int], str]] = {}
    for item in items:
        cam, _, rest = item.partition("=")
        size, _, fmt = rest.partition(":")
        if cam not in ("agentview", "wrist") or cam in out or fmt not in CAMERA_FORMATS:
            raise ValueError(f"--camera-setup: each of agentview and wrist once as CAM=WxH:FORMAT, FORMAT one of "
                             f"{', '.join(CAMERA_FORMATS)}, got {item!r}")
        out[cam] = (parse_camera(size, "--camera-setup"), fmt)
    if set(out) != {"agentview", "wrist"}:
        raise ValueError("--camera-setup: give agentview=WxH:FORMAT and wrist=WxH:FORMAT")
    return out


def camera_label(hw: tuple[int, int], fmt: str) -> str:
    return f"{hw[1]}x{hw[0]}_{fmt}"


def setup_label(cameras: dict[str, tuple[tuple[int, int], str]]) -> str:
    """"640x480_bgr8" when both cameras are alike, else "agentview_640x480_rgba8_wrist_800x600_png"."""
    labels = {cam: camera_label(*spec) for cam, spec in cameras.items()}
    if len(set(labels.values())) == 1:
        return labels["agentview"]
    return "_".join(f"{cam}_{labels[cam]}" for cam in ("agentview", "wrist"))


def bench_conversion(bags: list[str], specs: list[tuple[tuple[int, int], str]], image_size: int,
                     frames: int = 200) -> dict:
    """Per-frame cost (ms, median and p99) of turning one robot camera frame of each (size, format) into
    the checkpoint's image, in this process, exactly as policy_node does (convert.camera_msg_to_array);
    keyed ``WxH_format``."""
    from robossm_ros.nodes import convert  # deferred: imports the ROS message packages
    from robossm_ros.ros.latency_probe import camera_messages  # deferred: imports rclpy

    ep = read_episode(str(find_bags(bags)[0]))
    fit = CameraFit((image_size, image_size))
    out = {}
    for camera_hw, fmt in dict.fromkeys(specs):
        msgs = camera_messages(ep.agentview, camera_hw, fmt)
        convert.camera_msg_to_array(msgs[0], "camera", fit)  # first-call costs
        times = []
        for i in range(frames):
            t0 = time.perf_counter()
            convert.camera_msg_to_array(msgs[i % len(msgs)], "camera", fit)
            times.append((time.perf_counter() - t0) * 1e3)
        size = np.mean([len(m.data) for m in msgs])
        out[camera_label(camera_hw, fmt)] = {"ms_p50": round(float(np.percentile(times, 50)), 3),
                    "ms_p99": round(float(np.percentile(times, 99)), 3), "bytes_per_frame": int(size)}
    return out


def node_params(checkpoint: str, prompt_bags: list[str], mode: str, device: str, compile_step: bool = False,
                cameras: dict[str, tuple[tuple[int, int], str]] | None = None, camera_reliable: bool = True) -> dict:
    """The benchmarked policy_node's parameters. ``checkpoint`` is resolved here (a directory, either of its
    files, or ``pretrained:NAME``): the node runs in another directory, and ``pretrained:NAME`` read as a
    path would name no checkpoint there.

    Raises:
        CheckpointError: ``checkpoint`` names no checkpoint.
    """
    params = {"checkpoint": str(resolve_checkpoint(checkpoint).resolve()), "prompt_bags": list(prompt_bags),
              "mode": mode, "device": device, "control_rate_hz": load_contract().control_rate_hz,
              "compile_step": bool(compile_step)}
    for cam, (_, fmt) in (cameras or {}).items():
        if fmt not in RAW_FORMATS:
            params[f"{cam}.transport"] = "compressed"
        elif camera_reliable:
            params[f"{cam}.reliability"] = "reliable"  # raw frames over 512 KB: see latency_probe
    return params


def node_overhead(latency_ms: list[float], diagnostics: dict[str, str]) -> dict:
    """What the node adds to its own step: obs -> action minus the node's step, at p50 and p99 (ms).

    Both percentiles of each difference cover the same observations: the node's step figures are over its
    last STATS_WINDOW steps (the probe reads its diagnostics after the run), so the latencies are the last
    STATS_WINDOW answered ones. What is left is the probe's publishing, DDS both ways, the executor,
    conversion and pairing in the node; a difference of percentiles, not a percentile of differences (the
    node reports no per-observation step).
    """
    last = np.asarray(latency_ms[-STATS_WINDOW:], dtype=float)
    out = {}
    for q in (50, 99):
        step = float(diagnostics.get(f"step_latency_ms_p{q}", "nan"))
        out[f"overhead_ms_p{q}"] = round(float(np.percentile(last, q)) - step, 2) if last.size else float("nan")
    return out


def bench_latency(checkpoint: str, bags: list[str], prompt_demos: int, mode: str, duration_s: float,
                  rate_hz: float, device: str, install: str | None, compile_step: bool = False,
                  cameras: dict[str, tuple[tuple[int, int], str]] | None = None, camera_reliable: bool = True,
                  joint_layout: str = "contract") -> dict:
    """Latency and rate against a policy_node process in ``mode`` (with ``cameras``: each camera's
    robot-sized frames, ``{camera: ((H, W), format)}``; ``joint_layout``: see latency_probe.joint_state)."""
    from robossm_ros.ros.latency_probe import probe  # deferred: imports rclpy

    paths = [str(Path(p).resolve()) for p in find_bags(bags)]
    ep = read_episode(paths[0])
    frames = {"agentview": ep.agentview, "wrist": ep.wrist, "proprio": ep.proprio}
    params = node_params(checkpoint, paths[:prompt_demos], mode, device, compile_step, cameras, camera_reliable)
    with Launcher(install=install) as launch:
        node = launch.start("policy_node", params=params)
        try:
            res = probe(launch.domain_id, frames, rate_hz, duration_s, mode, cameras=cameras,
                        camera_reliable=camera_reliable, joint_layout=joint_layout, alive=node.alive)
        except Exception as exc:
            raise RuntimeError(f"{exc}\npolicy_node log ({node.log_path}):\n{node.log_text()}") from exc
        if not node.alive():
            raise RuntimeError(f"policy_node exited early:\n{node.log_text()}")
    out = res.summary()
    out["prompt_demos"] = min(prompt_demos, len(paths))
    out["observation_rate_hz"] = rate_hz
    out["image_size"] = list(np.asarray(ep.agentview.shape[1:3]).tolist())
    out["cameras"] = None if cameras is None else {
        cam: {"height": hw[0], "width": hw[1], "format": fmt,
              "reliability": "reliable" if fmt in RAW_FORMATS and camera_reliable else "best_effort"}
        for cam, (hw, fmt) in cameras.items()}
    out["fastdds_profile"] = os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")
    out["joint_layout"] = joint_layout
    out["compile_step"] = bool(compile_step)
    out["in_process_step_ms_p50"] = round(in_process_step_ms(checkpoint, paths, prompt_demos,
                                                             compile_step=compile_step), 3)
    # the node steps once per control period, not back to back: pace the in-process loop the same way
    out["in_process_paced_step_ms_p50"] = round(in_process_step_ms(
        checkpoint, paths, prompt_demos, steps=PACED_STEPS, compile_step=compile_step, period_s=1.0 / rate_hz), 3)
    out.update(node_overhead(res.latency_ms, res.diagnostics))
    step = float(res.diagnostics.get("step_latency_ms_p50", "nan"))
    out["node_step_vs_paced"] = round(step / out["in_process_paced_step_ms_p50"], 2)
    return out


def run(args: argparse.Namespace) -> int:
    # the figures depend on what else runs: record the load next to them
    result: dict = {"checkpoint": args.checkpoint, "bags": args.bags, "cpus": os.cpu_count(),
                    "load_avg_at_start": [round(x, 2) for x in os.getloadavg()]}
    if args.fastdds_profile:  # read at participant creation: the node (launcher env) and the probe
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(Path(args.fastdds_profile).resolve())
        result["fastdds_profile"] = os.environ["FASTDDS_DEFAULT_PROFILES_FILE"]
    try:
        if args.prefill_counts:
            pf = bench_prefill(args.checkpoint, args.bags, args.prefill_counts, args.repeat, args.device,
                               args.compile, args.threads)
            result["prefill"] = pf
            print(f"prompt prefill, {pf['torch_threads']} torch thread(s) (warm-up call {pf['warmup_s']:.2f} s):")
            print(f"  {'demos':>5} {'steps':>6} {'read bags s':>11} {'prefill s':>9}")
            for r in pf["rows"]:
                print(f"  {r['demos']:>5} {r['steps']:>6} {r['read_s']:>11.3f} {r['prefill_s']:>9.3f}")
        if args.camera and args.camera_setup:
            raise ValueError("give --camera (both cameras alike) or --camera-setup (each its own), not both")
        if args.camera_setup:
            runs = [parse_camera_setup(args.camera_setup)]
        elif args.camera:
            hw = parse_camera(args.camera)
            runs = [{"agentview": (hw, f), "wrist": (hw, f)} for f in args.camera_formats]
        else:
            runs = [None]
        if runs != [None]:
            size = checkpoint_image_size(args.checkpoint)
            conv = bench_conversion(args.bags, [spec for r in runs for spec in r.values()], size, args.conversion_frames)
            result["conversion"] = {"image_size": size, **conv}
            for label, c in conv.items():
                print(f"conversion {label.replace('_', ' ')} ({c['bytes_per_frame'] / 1e3:.0f} kB/frame) -> {size}x{size}, "
                      f"in process: p50 {c['ms_p50']:.2f} ms, p99 {c['ms_p99']:.2f} ms per frame")
        for mode, cameras in [(m, r) for m in args.modes for r in runs]:
            lat = bench_latency(args.checkpoint, args.bags, args.prompt_demos, mode, args.duration, args.rate,
                                args.device, args.install, args.compile_step, cameras=cameras,
                                camera_reliable=not args.fastdds_profile, joint_layout=args.joint_layout)
            label = "" if cameras is None else setup_label(cameras)
            key = f"latency_{mode}" + (f"_{label}" if label else "")
            result[key] = lat
            d = lat["node_diagnostics"]
            if cameras is not None:
                print(f"node conversion ({label.replace('_', ' ')}): agentview p50 {d.get('agentview_convert_ms_p50', '?')} "
                      f"ms, p99 {d.get('agentview_convert_ms_p99', '?')} ms; wrist p50 "
                      f"{d.get('wrist_convert_ms_p50', '?')} ms, p99 {d.get('wrist_convert_ms_p99', '?')} ms")
            print(f"obs->action over DDS, {mode}{' ' + label.replace('_', ' ') if label else ''}, "
                  f"joint states {args.joint_layout}, "
                  f"{lat['duration_s']:.0f} s at {args.rate:g} Hz: "
                  f"p50 {lat['latency_ms_p50']:.2f} ms, p99 {lat['latency_ms_p99']:.2f} ms, "
                  f"max {lat['latency_ms_max']:.2f} ms; {lat['actions_received']}/{lat['observations_sent']} "
                  f"answered, achieved {lat['achieved_rate_hz']:.2f} Hz; node step p50 "
                  f"{d.get('step_latency_ms_p50', '?')} ms, p99 {d.get('step_latency_ms_p99', '?')} ms (in process: "
                  f"{lat['in_process_step_ms_p50']:.2f} ms back to back, {lat['in_process_paced_step_ms_p50']:.2f} ms "
                  f"paced at {args.rate:g} Hz: node step {lat['node_step_vs_paced']:.2f}x paced)")
            print(f"  overhead = obs->action minus node step (last {STATS_WINDOW} observations): "
                  f"p50 {lat['overhead_ms_p50']:.2f} ms, p99 {lat['overhead_ms_p99']:.2f} ms")
    except (RuntimeError, TimeoutError, ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    result["load_avg_at_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"load average (1/5/15 min) at start {result['load_avg_at_start']}, at end {result['load_avg_at_end']} "
          f"on {result['cpus']} CPUs")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robossm bench ros", description=__doc__.splitlines()[0])
    register(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
