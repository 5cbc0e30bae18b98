"""Where the gripper first closes: which object an episode went for, from privileged simulator state.

A failed episode says little by itself: did the policy grasp the wrong item (it followed some task,
not the prompted one), grasp at nothing, or never close at all? At the first control step whose
commanded gripper action closes (``action[6] > 0``; the gripper is open after every reset), the
evaluation records the end-effector position and the nearest object of the task's scene in the
horizontal plane, and classifies the episode:

- ``near_target``: the nearest object is the task's target (its goal's object) and within
  :data:`RADIUS_M` in xy;
- ``near_other``: the nearest object is another item, within :data:`RADIUS_M`;
- ``elsewhere``: no object within :data:`RADIUS_M`;
- ``never_closed``: the gripper was never commanded to close. The record then says how close the
  end effector came to the target before the episode ended (``closest_xy_m``, ``closest_dz_m``: height
  above the target's origin at that step, ``closest_step``) and to any other item (``closest_other``,
  ``closest_other_xy_m``, ``closest_other_dz_m``): an arm that hovered above the target reads small xy
  and large dz, one that went for another item a small ``closest_other_xy_m``.

The candidates are the task's objects (``env.privileged()["objects"]``) less fixtures and the goal's
containers (the basket: ``In milk_1 basket_1_contain_region`` makes ``basket_1`` a container), so
"nearest" is always a graspable item. The state read is the observation the policy acted on, which
the wrapper has already computed: recording costs a few vector operations once per episode. None of
it ever reaches the policy.
"""
from __future__ import annotations

import csv
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

RADIUS_M = 0.05  # "near" an object: within 5 cm of its body origin in xy
CLASSES = ("near_target", "near_other", "elsewhere", "never_closed")


def goal_objects(goal: list[tuple[str, ...]], objects) -> tuple[str | None, set[str]]:
    """The target (first object of the first binary goal predicate) and the goal's containers.

    Args:
        goal: BDDL goal predicates, e.g. ``[("in", "milk_1", "basket_1_contain_region")]``.
        objects: the scene's object names (a region ``<object>_<region>`` names its object).

    Returns:
        (target or None, container object names).
    """
    names = sorted(objects, key=len, reverse=True)  # the longest prefix names the region's owner
    target, containers = None, set()
    for pred in goal:
        if len(pred) < 3:
            continue
        if target is None:
            target = pred[1]
        place = pred[2]
        owner = next((n for n in names if place == n or place.startswith(n + "_")), None)
        if owner is not None:
            containers.add(owner)
    return target, containers


def classify(eef_pos, objects: dict, target: str | None, exclude=(), radius: float = RADIUS_M) -> dict:
    """Classify one grasp: the nearest candidate object to the end effector in xy.

    Args:
        eef_pos: (3,) end-effector position (world, m) when the close was commanded.
        objects: ``{name: {"pos": (3,), ...}}`` as in ``LiberoEnv.privileged()["objects"]``.
        target: the task's target object name.
        exclude: names that are not candidates (fixtures, the goal's containers).
        radius: "near" threshold in xy (m).

    Returns:
        {"class", "eef_pos", "nearest", "nearest_xy_m", "nearest_dz_m", "target", "target_xy_m"}
    """
    eef = np.asarray(eef_pos, np.float64)
    cands = {n: np.asarray(o["pos"], np.float64) for n, o in objects.items() if n not in set(exclude)}
    dist = {n: float(np.hypot(*(p[:2] - eef[:2]))) for n, p in cands.items()}
    nearest = min(dist, key=dist.get) if dist else None
    if nearest is None or dist[nearest] > radius:
        cls = "elsewhere"
    else:
        cls = "near_target" if nearest == target else "near_other"
    return {"class": cls, "eef_pos": [round(float(v), 4) for v in eef],
            "nearest": nearest, "nearest_xy_m": round(dist[nearest], 4) if nearest else None,
            "nearest_dz_m": round(float(eef[2] - cands[nearest][2]), 4) if nearest else None,
            "target": target, "target_xy_m": round(dist[target], 4) if target in dist else None}


class GraspRecorder:
    """Watches the commanded gripper of one episode and classifies its first close.

    Built from an env with ``goal_predicates()`` and ``raw`` (LiberoEnv); for anything else (a test
    double) it records nothing and :meth:`result` is None.
    """

    def __init__(self, env):
        self.active = hasattr(env, "goal_predicates") and hasattr(env, "raw")
        self.target, self.exclude, self._result = None, set(), None
        self._closest: dict = {}  # the end effector's closest xy approach so far: to the target, to any other item
        if self.active:
            raw = env.raw
            objects = list(getattr(raw, "objects_dict", {})) + list(getattr(raw, "fixtures_dict", {}))
            self.target, containers = goal_objects(env.goal_predicates(), objects)
            self.exclude = set(getattr(raw, "fixtures_dict", {})) | containers

    def observe(self, step: int, obs: dict, action) -> None:
        """``action`` (clipped) was commanded at ``step`` (1-based) from observation ``obs``."""
        if not self.active or self._result is not None:
            return
        priv = obs.get("privileged")
        if priv is None:
            return
        if float(action[6]) <= 0.0:
            self._track_closest(step, priv)
            return
        self._result = {**classify(priv["eef_pos"], priv["objects"], self.target, self.exclude), "step": int(step)}

    def _track_closest(self, step: int, priv: dict) -> None:
        eef = np.asarray(priv["eef_pos"], np.float64)
        for name, obj in priv["objects"].items():
            if name in self.exclude:
                continue
            key = "closest" if name == self.target else "closest_other"
            pos = np.asarray(obj["pos"], np.float64)
            xy = float(np.hypot(*(eef[:2] - pos[:2])))
            if key not in self._closest or xy < self._closest[key]["xy"]:
                self._closest[key] = {"xy": xy, "dz": float(eef[2] - pos[2]), "step": int(step), "name": name}

    def _closest_record(self) -> dict:
        out = {}
        if "closest" in self._closest:
            c = self._closest["closest"]
            out |= {"closest_xy_m": round(c["xy"], 4), "closest_dz_m": round(c["dz"], 4), "closest_step": c["step"]}
        if "closest_other" in self._closest:
            c = self._closest["closest_other"]
            out |= {"closest_other": c["name"], "closest_other_xy_m": round(c["xy"], 4),
                    "closest_other_dz_m": round(c["dz"], 4)}
        return out

    def result(self) -> dict | None:
        if not self.active:
            return None
        if self._result is None:
            return {"class": "never_closed", "target": self.target, **self._closest_record()}
        return self._result


def _went_for_prompt(row: dict) -> bool:
    """The first close was near the prompt task's target, another object than the episode's target."""
    g, pt = row.get("grasp") or {}, row.get("prompt_target")
    return bool(pt) and pt != g.get("target") and g.get("class") == "near_other" and g.get("nearest") == pt


def tally(rows: list[dict]) -> list[dict]:
    """Per (label, prompt size) and episode subset (failed, all): how many episodes of each class.

    ``near_prompt_target`` counts the episodes whose nearest object at the first close was the
    target of the *prompt's* task where that is another task (a prompt-swap episode that went for
    the object the prompt showed); ``no_record`` those without a grasp record (older results).
    """
    groups: dict = defaultdict(lambda: {"failed": [], "all": []})
    for r in rows:
        key = (r["model"], int(r.get("prompt_demos", 0)))
        groups[key]["all"].append(r)
        if not r.get("success"):
            groups[key]["failed"].append(r)
    out = []
    for (label, n), subsets in sorted(groups.items()):
        for subset in ("failed", "all"):
            rs = subsets[subset]
            counts = Counter((r.get("grasp") or {}).get("class", "no_record") for r in rs)
            prompt_hit = sum(map(_went_for_prompt, rs))
            out.append({"label": label, "prompt_demos": n, "episodes": subset, "n": len(rs),
                        **{c: counts.get(c, 0) for c in CLASSES}, "near_prompt_target": prompt_hit,
                        "no_record": counts.get("no_record", 0)})
    return out


def format_tally(table: list[dict]) -> str:
    head = f"{'model':<24} {'N':>3} {'episodes':>8} {'n':>4} " + " ".join(f"{c:>12}" for c in CLASSES) + \
        f" {'prompt_obj':>10}"
    lines = [head]
    for t in table:
        lines.append(f"{t['label']:<24} {t['prompt_demos']:>3} {t['episodes']:>8} {t['n']:>4} "
                     + " ".join(f"{t[c]:>12}" for c in CLASSES) + f" {t['near_prompt_target']:>10}")
    return "\n".join(lines)


def write_tally(rows: list[dict], path: Path) -> list[dict]:
    """The tally of ``rows`` as CSV at ``path`` (nothing written for no rows). Returns the table."""
    table = tally(rows)
    if table:
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
    return table
