"""Frozen-encoder training: per-frame camera features computed once into a memory-mapped cache.

The two camera CNNs are most of an end-to-end CPU training step (every frame of every sample, forward
and backward). When they are frozen — taken from a trained checkpoint — their output for a frame never
changes, so it is computed once here and training runs the proprio MLP, the fuse MLP, the backbone and
the head only. Augmentation survives as ``copies`` augmented versions of every episode (colour jitter
drawn once per episode and camera, masks per frame: what :class:`~robossm_ros.train.dataset.Augment`
does to a sample's demo), plus copy 0, the clean frames, for validation.

Layout: ``<root>/<key>/`` holds ``<camera>.bin`` float32 arrays (copies + 1, frames, camera_feat) in
the frame order of the :class:`~robossm_ros.train.cache.DemoCache`, and ``index.json``. The key hashes
the image cache's fingerprint, the CNN weights, the number of copies, the augmentation and the seed,
so a cache made by other weights or other frames is never read; a build goes to a temporary directory
renamed into place, so an interrupted one leaves nothing half-written behind.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from robossm_ros.data.episode import CAMERAS
from robossm_ros.train.cache import DemoCache
from robossm_ros.train.dataset import Augment

FEATURES_VERSION = 1
ENCODE_CHUNK = 512  # frames per CNN forward while building


def encoder_fingerprint(cameras: nn.ModuleDict) -> str:
    """A hash of the camera CNNs' weights (names, shapes and values)."""
    h = hashlib.sha256()
    for name, t in sorted(cameras.state_dict().items()):
        a = t.detach().to("cpu", torch.float64).contiguous().numpy()
        h.update(f"{name} {a.shape}\n".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def feature_key(cache: DemoCache, cameras: nn.ModuleDict, copies: int, augment: Augment | None,
                seed: int) -> str:
    spec = {"version": FEATURES_VERSION, "frames": cache.fingerprint, "encoder": encoder_fingerprint(cameras),
            "copies": copies, "augment": asdict(augment) if augment else None, "seed": seed}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:16]


class FeatureCache:
    """Read-only view of built features: ``frames(i, copy)`` -> camera -> (T, camera_feat) float32."""

    def __init__(self, root: Path, cache: DemoCache):
        self.root, self.cache = Path(root), cache
        meta = json.loads((self.root / "index.json").read_text())
        if meta.get("version") != FEATURES_VERSION or meta.get("frames_fingerprint") != cache.fingerprint:
            raise ValueError(f"{self.root}: feature cache of other frames or another version; delete it to rebuild")
        self.key, self.copies, self.dim = meta["key"], int(meta["copies"]), int(meta["dim"])
        n = int(meta["frames"])
        self.arrays = {cam: np.memmap(self.root / f"{cam}.bin", dtype=np.float32, mode="r",
                                      shape=(self.copies + 1, n, self.dim)) for cam in CAMERAS}

    def frames(self, i: int, copy: int) -> dict[str, np.ndarray]:
        """Features of episode ``i`` of the image cache; copy 0 is clean, 1..copies augmented."""
        if not 0 <= copy <= self.copies:
            raise IndexError(f"feature copy {copy} out of range [0, {self.copies}]")
        e = self.cache.episodes[i]
        return {cam: a[copy, e.start:e.start + e.length] for cam, a in self.arrays.items()}


@torch.no_grad()
def build_feature_cache(cache: DemoCache, cameras: nn.ModuleDict, root: str | Path, copies: int = 4,
                        augment: Augment | None = None, seed: int = 0, quiet: bool = False) -> FeatureCache:
    """Compute (or reuse) every frame's camera features for ``copies`` augmented copies and a clean one.

    Args:
        cache: the image cache the features are of.
        cameras: camera name -> CNN (``policy.encoder.cameras``); run in its own dtype and device.
        root: directory of feature caches (one subdirectory per key).
        copies: augmented copies per episode (0 = clean features only; then ``augment`` is unused).
        augment: the augmentation of the copies (required when ``copies > 0``).
        seed: seed of the augmentation draws: copy k of episode i for camera c always uses
            ``(seed, i, k, c)``, whichever process builds it.

    Raises:
        ValueError: ``copies > 0`` without an augmentation, or ``copies < 0``.
    """
    if copies < 0 or (copies and augment is None):
        raise ValueError(f"feature copies={copies}: need copies >= 0 and an augmentation when copies > 0")
    if not copies:
        augment = None
    key = feature_key(cache, cameras, copies, augment, seed)
    final = Path(root) / key
    if (final / "index.json").is_file():
        try:
            return FeatureCache(final, cache)
        except (ValueError, KeyError, json.JSONDecodeError):
            shutil.rmtree(final, ignore_errors=True)
    tmp = final.with_name(final.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    n = sum(e.length for e in cache.episodes)
    dim = None
    try:
        outs = {}
        for c, cam in enumerate(CAMERAS):
            cnn = cameras[cam]
            param = next(cnn.parameters())
            for i in tqdm(range(len(cache.episodes)), desc=f"features {cam}", unit="demo", disable=quiet):
                e = cache.episodes[i]
                frames = cache.frames(i)[cam]
                for k in range(copies + 1):
                    imgs = frames if k == 0 else augment(frames, np.random.default_rng([seed, i, k, c]))
                    x = torch.from_numpy(np.array(imgs)).to(param.device)  # a copy: the memory map is read-only
                    f = torch.cat([cnn(x[j:j + ENCODE_CHUNK]).float() for j in range(0, len(x), ENCODE_CHUNK)])
                    if cam not in outs:
                        dim = f.shape[1]
                        outs[cam] = np.memmap(tmp / f"{cam}.bin", dtype=np.float32, mode="w+",
                                              shape=(copies + 1, n, dim))
                    outs[cam][k, e.start:e.start + e.length] = f.cpu().numpy()
        for a in outs.values():
            a.flush()
        del outs
        meta = {"version": FEATURES_VERSION, "key": key, "frames_fingerprint": cache.fingerprint,
                "encoder": encoder_fingerprint(cameras), "copies": copies, "dim": dim, "frames": n,
                "augment": asdict(augment) if augment else None, "seed": seed}
        (tmp / "index.json").write_text(json.dumps(meta, indent=1))
        shutil.rmtree(final, ignore_errors=True)
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return FeatureCache(final, cache)
