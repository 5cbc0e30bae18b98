"""Training cache: demo bags converted once into memory-mapped arrays.

Reading and decoding MCAP for every batch would cost more than the model step, so the bags are
flattened into four raw arrays (agentview, wrist, proprio, actions) concatenated over all episodes,
plus an index (``index.json``) of where each episode starts, its task and its source bag. Bags that
record ``/object_poses`` (training-only simulator ground truth) also give ``object_pos``: every frame's
world position of every object named in any bag (``DemoCache.objects``, NaN where a scene lacks it),
for an auxiliary loss (robossm_ros/train/auxiliary.py); it is never a policy input. The cache
is derived data: its fingerprint is the list of (bag, size, mtime) it was built from, and it is
rebuilt when the bags change. Writing goes to a temporary directory renamed into place, so an
interrupted build never leaves a half cache behind.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from robossm_ros.data.bag_discovery import bag_task, find_bags
from robossm_ros.data.contract import load_contract
from robossm_ros.data.bag_read import read_episode
from robossm_ros.data.episode import ACTION_DIM, PROPRIO_DIM, Episode, EpisodeInfo

CACHE_VERSION = 3
ARRAYS = ("agentview", "wrist", "proprio", "actions")


@dataclass
class CachedEpisode:
    """Where one episode lives in the cache arrays."""

    start: int
    length: int
    suite: str
    task: str
    language: str
    init_state_index: int
    bag: str
    prompt: bool = True
    """May serve as a prompt demonstration: a successful demonstration, not a policy's rollout (a DAgger
    bag, :mod:`robossm_ros.eval.dagger`), which is a training query only."""


def fingerprint(bags: list[Path], image_size: int) -> str:
    h = hashlib.sha256(f"v{CACHE_VERSION} image_size={image_size}\n".encode())
    for bag in bags:
        for f in (sorted(bag.iterdir()) if bag.is_dir() else [bag]):
            st = f.stat()
            h.update(f"{f} {st.st_size} {st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


class DemoCache:
    """Read-only view of a built cache: episodes by task, frames by global index (memory-mapped)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        meta = json.loads((self.root / "index.json").read_text())
        if meta.get("version") != CACHE_VERSION:
            raise ValueError(f"{self.root}/index.json: cache version {meta.get('version')}, expected "
                             f"{CACHE_VERSION}; delete the directory to rebuild")
        self.image_size = int(meta["image_size"])
        self.fingerprint = meta["fingerprint"]
        self.episodes = [CachedEpisode(**e) for e in meta["episodes"]]
        n = int(meta["frames"])
        s = self.image_size
        shapes = {"agentview": (n, s, s, 3), "wrist": (n, s, s, 3), "proprio": (n, PROPRIO_DIM),
                  "actions": (n, ACTION_DIM)}
        dtypes = {"agentview": np.uint8, "wrist": np.uint8, "proprio": np.float32, "actions": np.float32}
        self.arrays = {k: np.memmap(self.root / f"{k}.bin", dtype=dtypes[k], mode="r", shape=shapes[k])
                       for k in ARRAYS}
        self.objects: tuple[str, ...] = tuple(meta.get("objects", ()))
        """Names of the objects in ``object_positions`` (axis 1), sorted; empty if no bag recorded poses."""
        self.object_pos = (np.memmap(self.root / "object_pos.bin", dtype=np.float32, mode="r",
                                     shape=(n, len(self.objects), 3)) if self.objects else None)

    def object_positions(self, i: int) -> np.ndarray | None:
        """(T, len(objects), 3) world positions (m) of episode ``i``'s frames, NaN for an object its scene
        lacks (or for every object, if its bag recorded no poses); None if no bag of the cache has poses."""
        if self.object_pos is None:
            return None
        e = self.episodes[i]
        return self.object_pos[e.start:e.start + e.length]

    @property
    def tasks(self) -> list[str]:
        return sorted({e.task for e in self.episodes})

    def episodes_of(self, task: str, prompt: bool | None = None) -> list[int]:
        """Indices into ``self.episodes`` of one task, in bag order (``prompt``: only those that may, or
        may not, serve as prompt demonstrations)."""
        return [i for i, e in enumerate(self.episodes) if e.task == task and prompt in (None, e.prompt)]

    def frames(self, i: int) -> dict[str, np.ndarray]:
        """Arrays of episode ``i`` (views into the memory map; copy before writing)."""
        e = self.episodes[i]
        return {k: a[e.start:e.start + e.length] for k, a in self.arrays.items()}

    def episode(self, i: int) -> Episode:
        """Episode ``i`` as an Episode (images copied out of the map; float32 widened to float64)."""
        e, f = self.episodes[i], self.frames(i)
        proprio = f["proprio"].astype(np.float64)
        return Episode(
            agentview=np.array(f["agentview"]), wrist=np.array(f["wrist"]),
            joint_pos=proprio[:, :7].copy(), gripper=proprio[:, 7:].copy(),
            actions=f["actions"].astype(np.float64),
            stamps_ns=np.arange(e.length, dtype=np.int64) * load_contract().period_ns,
            info=EpisodeInfo(e.suite, e.task, e.language, e.init_state_index, True))


def build_cache(bag_roots: list[str | Path], cache_dir: str | Path, image_size: int,
                skip_bad: bool = False, quiet: bool = False) -> DemoCache:
    """Build (or reuse) the cache of all bags under ``bag_roots``.

    Args:
        bag_roots: bag directories or directories containing bags (searched recursively).
        cache_dir: where the cache lives; reused when its fingerprint matches the bags.
        image_size: every bag must have square images of this size.
        skip_bad: skip unreadable bags (listed on stderr) instead of failing.

    Raises:
        ValueError / robossm_ros.data.bag_format.BagError: a bag is unreadable or has another image size.
    """
    cache_dir = Path(cache_dir)
    bags = [b.resolve() for b in find_bags(bag_roots)]
    fp = fingerprint(bags, image_size)
    if (cache_dir / "index.json").is_file():
        try:
            cache = DemoCache(cache_dir)
            if cache.fingerprint == fp:
                return cache
        except (ValueError, KeyError, json.JSONDecodeError):
            pass  # stale or foreign: rebuild below
    tmp = cache_dir.with_name(cache_dir.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    files = {k: open(tmp / f"{k}.bin", "wb") for k in ARRAYS}
    episodes: list[CachedEpisode] = []
    poses: list[tuple[tuple[str, ...], np.ndarray] | None] = []  # per episode: (names, (T, n, 3))
    skipped: list[tuple[str, str]] = []
    frames = 0
    try:
        for bag in tqdm(bags, desc="caching demo bags", unit="bag", disable=quiet):
            try:
                ep = read_episode(bag)
            except ValueError as exc:
                if not skip_bad:
                    raise
                skipped.append((str(bag), str(exc)))
                continue
            if ep.image_size != (image_size, image_size):
                msg = f"{bag}: images are {ep.image_size}, the cache expects {image_size}x{image_size}"
                if not skip_bad:
                    raise ValueError(msg)
                skipped.append((str(bag), msg))
                continue
            files["agentview"].write(np.ascontiguousarray(ep.agentview).tobytes())
            files["wrist"].write(np.ascontiguousarray(ep.wrist).tobytes())
            files["proprio"].write(ep.proprio.astype(np.float32).tobytes())
            files["actions"].write(ep.actions.astype(np.float32).tobytes())
            poses.append(None if ep.object_poses is None else
                         (ep.object_poses.names, ep.object_poses.poses[:, :, :3].astype(np.float32)))
            i = ep.info
            episodes.append(CachedEpisode(frames, len(ep), i.suite, bag_task(bag, i), i.language,
                                          i.init_state_index, str(bag),
                                          prompt=i.demonstration))
            frames += len(ep)
    finally:
        for f in files.values():
            f.close()
    if not episodes:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ValueError(f"no readable demo bags under {list(map(str, bag_roots))}")
    for path, why in skipped:
        print(f"[cache] skipped {path}: {why}", flush=True)
    objects = sorted({n for p in poses if p is not None for n in p[0]})
    if objects:
        column = {n: j for j, n in enumerate(objects)}
        with open(tmp / "object_pos.bin", "wb") as f:
            for e, p in zip(episodes, poses):
                block = np.full((e.length, len(objects), 3), np.nan, np.float32)
                if p is not None:
                    block[:, [column[n] for n in p[0]]] = p[1]
                f.write(block.tobytes())
    meta = {"version": CACHE_VERSION, "image_size": image_size, "fingerprint": fp, "frames": frames,
            "episodes": [asdict(e) for e in episodes], "skipped": skipped, "objects": objects}
    (tmp / "index.json").write_text(json.dumps(meta, indent=1))
    if cache_dir.exists():
        shutil.rmtree(cache_dir)
    tmp.rename(cache_dir)
    return DemoCache(cache_dir)
