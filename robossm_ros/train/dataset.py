"""ICIL training samples: N_train prompt demonstrations + one query demonstration of one task.

Following the paper, a sample concatenates in time ``prompt_demos`` demonstrations and a query
demonstration, all distinct and of the same training task; the loss supervises the actions of every
prompt and query step. An epoch uses every training episode once as the query. Sampling and
augmentation draw from a generator seeded by (seed, epoch, sample index) only, so a sample is the
same whichever process (or DDP rank) builds it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from robossm_ros.data.episode import ACTION_NAMES, CAMERAS
from robossm_ros.models.encoders import FEATURE_SUFFIX
from robossm_ros.train.cache import DemoCache


@dataclass
class Augment:
    """Paper augmentation: colour jitter and random square masks.

    Attributes:
        jitter: brightness, contrast and saturation factors drawn from [1 - jitter, 1 + jitter]
            (0.3 in the paper), one draw per camera per demonstration, so lighting is consistent in time.
        max_masks: up to this many masks per frame (8 in the paper).
        mask_frac: mask side as a fraction of the image side (16 px at 128 px = 1/8).
    """

    jitter: float = 0.3
    max_masks: int = 8
    mask_frac: float = 1 / 8

    def __call__(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        # frames: (T, H, W, 3) uint8 -> augmented copy, uint8
        x = frames.astype(np.float32)
        b, c, s = rng.uniform(1 - self.jitter, 1 + self.jitter, size=3)
        x *= b
        mean = x.mean(axis=(1, 2, 3), keepdims=True)
        x = (x - mean) * c + mean
        gray = x @ np.array([0.299, 0.587, 0.114], np.float32)
        x = (x - gray[..., None]) * s + gray[..., None]
        T, H, W, _ = x.shape
        side = max(1, round(self.mask_frac * H))
        if self.max_masks > 0:
            counts = rng.integers(0, self.max_masks + 1, size=T)
            for t in np.nonzero(counts)[0]:
                ys = rng.integers(0, H - side + 1, size=counts[t])
                xs = rng.integers(0, W - side + 1, size=counts[t])
                for y0, x0 in zip(ys, xs):
                    x[t, y0:y0 + side, x0:x0 + side] = 0.0
        return np.clip(x + 0.5, 0, 255).astype(np.uint8)


GRIPPER = ACTION_NAMES.index("gripper")  # the gripper command's index in an action


def lead_gripper(actions: np.ndarray, lead: int) -> np.ndarray:
    """``actions`` with the gripper command taken ``lead`` steps ahead (the last ``lead`` steps keep the
    final command); the arm components are untouched.

    A policy that sees its fingers learns "keep closing once the fingers move", never when to start: the
    only step whose label says close while the fingers are still open is the expert's first close. With
    the label led by a few steps, the last open-handed steps of the approach say close too, and the
    decision has to come from where the hand is.
    """
    if lead <= 0 or len(actions) == 0:
        return actions
    out = np.array(actions, copy=True)
    k = min(lead, len(actions) - 1)
    if k:
        out[:-k, GRIPPER] = actions[k:, GRIPPER]
        out[-k:, GRIPPER] = actions[-1, GRIPPER]
    return out


class ICILDataset:
    """Deterministic prompt+query samples over a subset of a cache's episodes.

    Args:
        cache: the demo cache.
        episodes: cache episode indices this dataset may use (e.g. the training split).
        prompt_demos: N_train, the number of prompt demonstrations before the query.
        query_episodes: episodes that serve as queries (default: all of ``episodes``); prompts are
            drawn from ``episodes`` of the same task that may be prompts (``CachedEpisode.prompt``: not a
            DAgger rollout), never the query itself.
        augment: augmentation, or None (validation).
        language: task -> (384,) embedding for the language-conditioned variants, or None.
        seed: base seed.
        features: precomputed camera features (frozen-encoder training,
            :mod:`robossm_ros.train.features`): samples then carry "<camera>_feat" (T, camera_feat) instead
            of images; each demo of a sample takes one of the augmented copies (per camera) when
            ``augment`` is set, the clean copy 0 otherwise.
        objects: samples also carry "object_pos" (T, n_objects, 3), every object's world position per
            frame (training-only ground truth for :mod:`robossm_ros.train.auxiliary`; the cache must have it).
        gripper_lead: supervise the demonstrations' gripper command this many steps ahead (:func:`lead_gripper`;
            policy rollouts keep their labels); 0 = as recorded.
        prompt_demos_max: varied prompt lengths: each sample draws its number of prompt demos uniformly from
            ``prompt_demos..prompt_demos_max``, capped at the query's task's other demonstrations (0 = always
            ``prompt_demos``). Seeded per sample like the rest of the draw.

    Raises:
        ValueError: a query's task has fewer than ``prompt_demos`` other episodes.
    """

    def __init__(self, cache: DemoCache, episodes: list[int], prompt_demos: int,
                 query_episodes: list[int] | None = None, augment: Augment | None = None,
                 language: dict[str, np.ndarray] | None = None, seed: int = 0, features=None,
                 objects: bool = False, gripper_lead: int = 0, prompt_demos_max: int = 0):
        if objects and cache.object_pos is None:
            raise ValueError(f"{cache.root}: no bag of this cache recorded object poses (/object_poses)")
        self.cache, self.prompt_demos, self.augment, self.objects = cache, prompt_demos, augment, objects
        self.language, self.seed, self.features = language, seed, features
        self.gripper_lead = int(gripper_lead)
        self.prompt_demos_max = max(int(prompt_demos_max), prompt_demos)
        self.by_task: dict[str, list[int]] = {}  # the prompt pool: demonstrations, never policy rollouts
        for i in episodes:
            if cache.episodes[i].prompt:
                self.by_task.setdefault(cache.episodes[i].task, []).append(i)
        self.queries = list(episodes if query_episodes is None else query_episodes)
        for q in self.queries:
            task = cache.episodes[q].task
            others = [i for i in self.by_task.get(task, []) if i != q]
            if len(others) < prompt_demos:
                raise ValueError(f"task {task!r}: {len(others)} other demonstration(s) for the prompt of a "
                                 f"query, prompt_demos={prompt_demos} needs {prompt_demos} (more demos, or a "
                                 "smaller prompt_demos or val_demos)")
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.queries)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def order(self) -> np.ndarray:
        """This epoch's query order (a permutation of range(len(self)))."""
        return np.random.default_rng([self.seed, self.epoch, 7]).permutation(len(self))

    def draw(self, k: int) -> tuple[list[int], np.random.Generator]:
        """Sample ``k``'s cache episodes (the prompt demos, then the query) and the generator that goes on to
        draw its augmentation: both depend on (seed, epoch, k) only."""
        rng = np.random.default_rng([self.seed, self.epoch, k])
        q = self.queries[k]
        others = [i for i in self.by_task[self.cache.episodes[q].task] if i != q]
        n = self.prompt_demos
        if self.prompt_demos_max > n:
            n = min(int(rng.integers(n, self.prompt_demos_max + 1)), len(others))
        prompt = list(rng.choice(others, size=n, replace=False)) if n else []
        return [int(i) for i in prompt + [q]], rng

    def __getitem__(self, k: int) -> dict[str, np.ndarray]:
        episodes, rng = self.draw(k)
        task = self.cache.episodes[episodes[-1]].task
        parts = [self.cache.frames(i) for i in episodes]
        sample = {}
        if self.features is not None:
            for cam in CAMERAS:
                copies = (rng.integers(1, self.features.copies + 1, size=len(episodes))
                          if self.augment and self.features.copies else np.zeros(len(episodes), int))
                sample[f"{cam}{FEATURE_SUFFIX}"] = np.concatenate(
                    [self.features.frames(i, int(c))[cam] for i, c in zip(episodes, copies)])
        else:
            for key in CAMERAS:
                frames = [self.augment(p[key], rng) if self.augment else np.array(p[key]) for p in parts]
                sample[key] = np.concatenate(frames)
        sample["proprio"] = np.concatenate([p["proprio"] for p in parts]).astype(np.float32)
        # the lead applies to demonstrations: a DAgger rollout's label is already the expert's for that state
        leads = [self.gripper_lead if self.cache.episodes[i].prompt else 0 for i in episodes]
        sample["actions"] = np.concatenate([lead_gripper(p["actions"], k) for p, k in zip(parts, leads)]
                                           ).astype(np.float32)
        # query_mask marks the query steps (validation reports query-only loss as well)
        sample["query_mask"] = np.concatenate([np.zeros(len(p["actions"]), bool) for p in parts[:-1]]
                                              + [np.ones(len(parts[-1]["actions"]), bool)])
        if self.language is not None:
            sample["language"] = np.asarray(self.language[task], np.float32)
        if self.objects:
            sample["object_pos"] = np.concatenate([self.cache.object_positions(i) for i in episodes])
        return sample


def collate(samples: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
    """Pad samples to the longest in time; ``mask`` is False on padding (excluded from the loss).
    ``object_pos`` pads with NaN (an absent object), everything else with 0."""
    T = max(len(s["actions"]) for s in samples)
    out: dict[str, torch.Tensor] = {}
    keys = [k for k in (*CAMERAS, *(f"{c}{FEATURE_SUFFIX}" for c in CAMERAS)) if k in samples[0]]
    extra = ("object_pos",) if "object_pos" in samples[0] else ()
    for key in (*keys, "proprio", "actions", "query_mask", *extra):
        first = samples[0][key]
        pad = np.nan if key == "object_pos" else 0  # an absent object is NaN, so is its padding
        buf = np.full((len(samples), T) + first.shape[1:], pad, first.dtype)
        for b, s in enumerate(samples):
            buf[b, :len(s[key])] = s[key]
        out[key] = torch.from_numpy(buf)
    mask = np.zeros((len(samples), T), bool)
    for b, s in enumerate(samples):
        mask[b, :len(s["actions"])] = True
    out["mask"] = torch.from_numpy(mask)
    if "language" in samples[0]:
        out["language"] = torch.from_numpy(np.stack([s["language"] for s in samples]))
    return out
