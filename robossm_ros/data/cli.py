"""``robossm bags ...``: inspect, play and benchmark demonstration bags.

- ``robossm bags inspect PATH [PATH...]``: topics, types, message counts, duration, demo info.
- ``robossm bags play ...``: publish a bag over ROS 2 (implemented in robossm_ros.nodes.bag_player,
  imported only when used so this module stays ROS-free).
- ``robossm bags bench PATH_OR_DIR``: read throughput (MB/s, episodes/s); with ``--synthetic N``
  it first writes N synthetic episodes there and reports write throughput too.
"""
from __future__ import annotations

import argparse
import importlib
import json
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from robossm_ros.data.bag_discovery import find_bags
from robossm_ros.data.bag_format import BagError
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.bag_summary import summarize_bag
from robossm_ros.data.bag_write import write_episode
from robossm_ros.data.contract import TopicMap, load_contract
from robossm_ros.data.episode import Episode, EpisodeInfo


def synthetic_episode(steps: int = 200, image_size: int = 64, seed: int = 0, noise: float = 3.0) -> Episode:
    """A demo-shaped Episode with images that compress roughly like renders (not uniform noise).

    Each camera shows a smooth colour gradient, a moving blob (the 'object') and sensor noise;
    joints, gripper and actions are smooth curves in their real ranges. For benchmarks and tests.

    Args:
        steps: T, number of control steps.
        image_size: S, images are (T, S, S, 3).
        seed: the random seed; equal seeds give equal episodes.
        noise: std of per-pixel Gaussian noise (0 = noise-free, like a simulator render); it is
            what decides how well zstd compresses the bag.
    """
    if steps < 1 or image_size < 1 or noise < 0:
        raise ValueError(f"steps, image_size must be >= 1 and noise >= 0, got {steps}, {image_size}, {noise}")
    rng = np.random.default_rng(seed)
    t = np.arange(steps) / load_contract().control_rate_hz  # (T,) seconds
    yy, xx = np.mgrid[0:image_size, 0:image_size] / max(image_size - 1, 1)  # (S, S) in [0, 1]

    def camera() -> np.ndarray:
        base = rng.uniform(40, 200, 3) + rng.uniform(-60, 60, 3) * (xx[..., None] + yy[..., None]) / 2
        cx = 0.5 + 0.3 * np.sin(2 * np.pi * t / rng.uniform(4, 8) + rng.uniform(0, 6))  # (T,)
        cy = 0.5 + 0.3 * np.cos(2 * np.pi * t / rng.uniform(4, 8) + rng.uniform(0, 6))
        d2 = (xx[None] - cx[:, None, None]) ** 2 + (yy[None] - cy[:, None, None]) ** 2  # (T, S, S)
        blob = np.exp(-d2 / 0.01)[..., None] * (rng.uniform(0, 255, 3) - base)  # (T, S, S, 3)
        img = base[None] + blob + rng.normal(0, noise, (steps, image_size, image_size, 3))
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)  # (T, S, S, 3)

    phase = rng.uniform(0, 2 * np.pi, 9)
    joints = 0.5 * np.sin(t[:, None] * 0.7 + phase[None, :7])  # (T, 7) rad
    gripper = 0.02 + 0.02 * np.sin(t[:, None] * 0.5 + phase[None, 7:])  # (T, 2) m
    actions = np.clip(np.concatenate([0.8 * np.sin(t[:, None] * 1.3 + phase[None, :6]),
                                      np.sign(np.sin(t[:, None] * 0.4))], axis=1), -1, 1)  # (T, 7)
    stamps = 1_700_000_000 * 10**9 + np.arange(steps, dtype=np.int64) * load_contract().period_ns
    return Episode(agentview=camera(), wrist=camera(), joint_pos=joints, gripper=gripper,
                   actions=actions.astype(np.float64), stamps_ns=stamps,
                   info=EpisodeInfo(suite="synthetic", task=f"synthetic_{seed}",
                                    language="a synthetic demonstration", init_state_index=seed))


def _topics(args) -> TopicMap:
    return TopicMap.from_overrides(args.topic)


def _fmt_ns(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")


def _print_summary(s, out) -> None:
    print(f"bag: {s.path}", file=out)
    print(f"  storage {s.storage}, compression {s.compression}, {s.size_bytes / 1e6:.3f} MB on disk", file=out)
    print(f"  {s.message_count} messages, duration {s.duration_ns / 1e9:.3f} s, start {_fmt_ns(s.start_ns)}",
          file=out)
    width = max([5] + [len(t) for t, _, _ in s.topics])
    tw = max([4] + [len(ty) for _, ty, _ in s.topics])
    print(f"  {'topic':<{width}}  {'type':<{tw}}  count", file=out)
    for topic, ty, count in s.topics:
        print(f"  {topic:<{width}}  {ty:<{tw}}  {count:>5}", file=out)
    if s.info is None:
        print("  demo_info: none (a bag recorded elsewhere: the task label comes from the caller)", file=out)
    else:
        i = s.info
        print(f"  suite: {i.suite}\n  task: {i.task}\n  language: {i.language}\n"
              f"  init_state_index: {i.init_state_index}\n  success: {i.success}", file=out)


def cmd_inspect(args) -> int:
    try:
        topics = _topics(args)
        bags = find_bags(args.paths)
    except ValueError as exc:  # BagError is one
        print(f"error: {exc}", file=sys.stderr)
        return 1
    failed = 0
    rows = []
    for bag in bags:
        try:
            s = summarize_bag(bag, topics)
        except BagError as exc:
            failed += 1
            print(f"error: {exc}", file=sys.stderr)
            continue
        check = None
        if args.check:
            try:
                ep = read_episode(bag, topics=topics)
                check = f"OK: {len(ep)} steps, images {ep.image_size[0]}x{ep.image_size[1]}"
            except BagError as exc:
                failed += 1
                check = "FAILED (see stderr)"
                print(f"error: {exc}", file=sys.stderr)
        if args.json:
            rows.append(s.as_dict() | ({"check": check} if args.check else {}))
        else:
            _print_summary(s, sys.stdout)
            if check:
                print(f"  check: {check}")
    if args.json:
        print(json.dumps(rows, indent=2))
    return 1 if failed else 0


def cmd_play(args) -> int:
    try:
        player = importlib.import_module("robossm_ros.nodes.bag_player")  # deferred: imports rclpy
    except ImportError as exc:  # module not written yet, or rclpy / its RMW missing
        print(f"error: `robossm bags play` needs robossm_ros.nodes.bag_player and ROS 2 (rclpy), "
              f"which could not be imported: {exc}", file=sys.stderr)
        return 1
    return int(player.main(list(args.player_args)) or 0)


def _bag_bytes(bag: Path) -> int:
    return sum(p.stat().st_size for p in bag.iterdir() if p.is_file()) if bag.is_dir() else bag.stat().st_size


def cmd_bench(args) -> int:
    root = Path(args.path)
    if args.synthetic:
        if root.exists() and any(root.iterdir()):
            print(f"error: {root}: --synthetic writes new bags and needs an empty or new directory", file=sys.stderr)
            return 1
        eps = [synthetic_episode(args.steps, args.image_size, seed=args.seed + i, noise=args.noise)
               for i in range(args.synthetic)]
        t0 = time.perf_counter()
        for i, ep in enumerate(eps):
            write_episode(root / f"synthetic_{i:03d}", ep)
        dt = time.perf_counter() - t0
        mb = sum(_bag_bytes(root / f"synthetic_{i:03d}") for i in range(len(eps))) / 1e6
        print(f"write: {len(eps)} episodes x {args.steps} steps at {args.image_size} px (noise {args.noise:g}): "
              f"{mb:.2f} MB on disk "
              f"({mb / len(eps):.3f} MB/episode) in {dt:.2f} s = {mb / dt:.1f} MB/s, "
              f"{len(eps) / dt:.2f} episodes/s")
    try:
        bags = find_bags(root)
    except BagError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    disk_mb = sum(_bag_bytes(b) for b in bags) / 1e6
    times, steps, raw_mb = [], 0, 0.0
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        steps, raw = 0, 0
        for bag in bags:
            try:
                ep = read_episode(bag)
            except BagError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1
            steps += len(ep)
            raw += ep.agentview.nbytes + ep.wrist.nbytes + ep.joint_pos.nbytes + ep.gripper.nbytes + ep.actions.nbytes
        times.append(time.perf_counter() - t0)
        raw_mb = raw / 1e6
    dt = statistics.median(times)
    print(f"read: {len(bags)} episodes, {steps} steps, {disk_mb:.2f} MB on disk ({raw_mb:.2f} MB decoded) "
          f"in {dt:.2f} s (median of {args.repeat}) = {disk_mb / dt:.1f} MB/s on disk, "
          f"{raw_mb / dt:.1f} MB/s decoded, {len(bags) / dt:.2f} episodes/s, {steps / dt:.0f} steps/s")
    return 0


def register(parser: argparse.ArgumentParser) -> None:
    """Add ``inspect``, ``play`` and ``bench`` under the ``bags`` group parser."""
    sub = parser.add_subparsers(dest="bags_command", metavar="{inspect,play,bench}")
    topic_help = ("map a role to the bag's topic name, e.g. wrist_image=/hand/image_raw "
                  "(roles: agentview_image, wrist_image, joint_states, action, demo_info, namespace)")

    p = sub.add_parser("inspect", help="print topics, types, counts, duration and demo info of bags")
    p.add_argument("paths", nargs="+", metavar="PATH", help="bag directories, directories of bags or globs")
    p.add_argument("--topic", action="append", default=[], metavar="ROLE=TOPIC", help=topic_help)
    p.add_argument("--check", action="store_true", help="also read every bag fully as an episode")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=cmd_inspect)

    # Everything after `play` (options included, even --help) goes to the player untouched: a
    # prefix character no argument uses keeps argparse from reading any of it as an option here.
    p = sub.add_parser("play", help="publish a bag onto its ROS 2 topics with its original timing",
                       add_help=False, prefix_chars="\x01")
    p.add_argument("player_args", nargs="*", help="arguments of robossm_ros.nodes.bag_player.main(argv)")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("bench", help="measure bag read (and with --synthetic, write) throughput")
    p.add_argument("path", metavar="PATH_OR_DIR", help="a bag or a directory of bags")
    p.add_argument("--synthetic", type=int, default=0, metavar="N",
                   help="first write N synthetic episodes into PATH_OR_DIR (must be empty or new)")
    p.add_argument("--steps", type=int, default=200, help="steps per synthetic episode")
    p.add_argument("--image-size", type=int, default=64, help="image size of synthetic episodes (px)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first synthetic episode")
    p.add_argument("--noise", type=float, default=3.0,
                   help="pixel noise std of synthetic images (0: noise-free like a render)")
    p.add_argument("--repeat", type=int, default=1, help="read passes; the median is reported")
    p.set_defaults(func=cmd_bench)
