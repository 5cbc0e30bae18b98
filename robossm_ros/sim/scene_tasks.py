"""Scene tasks: new LIBERO tasks made from an existing task's scene with another object as the goal.

A LIBERO-Object scene holds six grocery items and a basket, and its task names one of them. Its first
camera image therefore already says which item to take, so a policy trained on one task per scene
never needs its prompt. A *scene task* keeps the scene exactly (the same BDDL objects, regions and
placement, the same 50 fixed init states) and changes only the goal: "that other item in the basket",
with its own ``obj_of_interest`` and language. Four to six tasks then share each scene and only the
prompt tells them apart.

Each scene task is a real BDDL file (``sim/bddl/<benchmark>/<name>.bddl``, shipped with the package and
made by :func:`derive_bddl` from the installed LIBERO file): LIBERO parses it, builds the scene and
checks the goal itself. Names follow LIBERO-90's scene-prefixed style:
``OBJECT_SCENE_<SCENE TARGET>_pick_up_the_<item>_and_place_it_in_the_basket``; the scene's own target
keeps its LIBERO name.

A *layout* of a scene (``OBJECT_SCENE_<SCENE TARGET>_LAYOUT<k>_pick_up_the_<item>...``, k >= 1) keeps its
objects, regions and basket but deals the items to the regions in another order (a fixed derangement
per scene and k, :func:`layout_permutation`): every item stands where another one stood. In the shipped
scenes each item always stands in the same place, so a policy can learn *where* each item is and use
the prompt only to say *which*; across layouts the same item is in different places, and only what
the prompt shows - the hand going there - says where this task's item is. A layout has no fixed init
states (LIBERO's would put the items back): its scenes are the placement sampler's (indices 1000+).
"""
from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BDDL_DIR = Path(__file__).with_name("bddl")
_PREFIX = "OBJECT_SCENE_"
_PICK = "_pick_up_the_"
_TAIL = "_and_place_it_in_the_basket"
_LAYOUT = "_LAYOUT"
MAX_LAYOUT = 99
"""Layouts are numbered 1..MAX_LAYOUT (0 is the scene as LIBERO ships it)."""


@dataclass(frozen=True)
class SceneTask:
    """A task made from another task's scene."""

    name: str
    """This task's name, e.g. ``OBJECT_SCENE_KETCHUP_pick_up_the_milk_and_place_it_in_the_basket``."""
    base_task: str
    """The LIBERO task whose scene (BDDL objects, regions, init states) it uses."""
    target: str
    """The BDDL object instance to put in the basket, e.g. ``milk_1``."""
    language: str
    """Its instruction as LIBERO's Task gives it (``"pick up the milk and place it in the basket"``)."""
    layout: int = 0
    """Which layout of the scene (0: as LIBERO ships it; k >= 1: :func:`layout_permutation`)."""

    @property
    def bddl_language(self) -> str:
        """The instruction as LIBERO-Object's BDDL files word it (``"Pick the milk and ..."``)."""
        return "Pick" + self.language[len("pick up"):]


def scene_task_name(base_task: str, item: str, layout: int = 0) -> str:
    """The name of the task "``item`` in the basket" in the scene of LIBERO-Object task ``base_task``.

    ``item`` is an object category (``"milk"``); in layout 0 the scene's own target gives
    ``base_task`` itself.

    Raises:
        ValueError: ``base_task`` is not a LIBERO-Object style "pick up the X and place it in the
            basket" name, or ``layout`` is not in 0..MAX_LAYOUT.
    """
    scene = _object_of(base_task)
    if not isinstance(layout, int) or isinstance(layout, bool) or not 0 <= layout <= MAX_LAYOUT:
        raise ValueError(f"layout must be an int in [0, {MAX_LAYOUT}], got {layout!r}")
    if layout == 0:
        if item == scene:
            return base_task
        return f"{_PREFIX}{scene.upper()}{_PICK}{item}{_TAIL}"
    return f"{_PREFIX}{scene.upper()}{_LAYOUT}{layout}{_PICK}{item}{_TAIL}"


def _object_of(task: str) -> str:
    m = re.fullmatch(r"pick_up_the_(?P<obj>[a-z_]+?)_and_place_it_in_the_basket", task)
    if not m:
        raise ValueError(f"{task!r} is not a LIBERO-Object task name (pick_up_the_<item>_and_place_it_"
                         f"in_the_basket)")
    return m.group("obj")


def parse_scene_task(name: str) -> SceneTask | None:
    """The scene task called ``name``, or None when the name is not of the scene-task form."""
    m = re.fullmatch(rf"{_PREFIX}(?P<scene>[A-Z_]+?)(?:{_LAYOUT}(?P<layout>[1-9][0-9]?))?{_PICK}"
                     rf"(?P<item>[a-z_]+?){_TAIL}", name)
    if not m:
        return None
    scene, item = m.group("scene").lower(), m.group("item")
    return SceneTask(name=name, base_task=f"pick_up_the_{scene}{_TAIL}", target=f"{item}_1",
                     language=f"pick up the {item.replace('_', ' ')} and place it in the basket",
                     layout=int(m.group("layout") or 0))


def layout_of(task: str) -> int:
    """The layout number of a task (0 for LIBERO's own tasks and scene tasks in the shipped layout)."""
    derived = parse_scene_task(task)
    return derived.layout if derived is not None else 0


def target_of(task: str) -> str | None:
    """The object a LIBERO-Object style task puts in the basket (``milk_1``), None for other names."""
    derived = parse_scene_task(task)
    if derived is not None:
        return derived.target
    m = re.fullmatch(r"pick_up_the_(?P<obj>[a-z_]+?)_and_place_it_in_the_basket", task)
    return f"{m.group('obj')}_1" if m else None


def _section(text: str, head: str) -> tuple[int, int]:
    """Start and end offsets of the balanced ``(<head> ...)`` form in a BDDL text."""
    start = text.find(f"({head}")
    if start < 0:
        raise ValueError(f"BDDL has no ({head} ...) section")
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            depth -= 1
            if depth == 0:
                return start, i + 1
    raise ValueError(f"BDDL section ({head} ...) is not closed")


def bddl_objects(text: str) -> list[str]:
    """The object instances declared in a BDDL ``(:objects ...)`` section, in order."""
    a, b = _section(text, ":objects")
    return [line.split(" - ")[0].strip() for line in text[a:b].splitlines() if " - " in line]


def _init_placements(text: str) -> tuple[int, int, list[tuple[str, str]]]:
    """The ``(:init ...)`` section's offsets and its ``(On <object> <region>)`` facts, in order."""
    a, b = _section(text, ":init")
    facts = re.findall(r"\(On (\S+) (\S+)\)", text[a:b])
    return a, b, facts


def layout_permutation(scene: str, items: list[str], layout: int) -> list[str]:
    """Which item stands in each item's place in ``layout`` of ``scene``: ``out[i]`` takes ``items[i]``'s
    region. Layout 0 is the identity; layout k >= 1 a derangement (no item keeps its place) drawn from
    a generator seeded by the scene and k, so it is the same on every machine and every run.

    Raises:
        ValueError: fewer than two items (nothing to deal).
    """
    if layout == 0:
        return list(items)
    if len(items) < 2:
        raise ValueError(f"scene {scene!r}: a layout needs at least two items, got {items}")
    rng = np.random.default_rng([zlib.crc32(scene.encode()), int(layout)])
    while True:
        order = [items[i] for i in rng.permutation(len(items))]
        if all(o != i for o, i in zip(order, items)):
            return order


def derive_bddl(base_text: str, task: SceneTask) -> str:
    """The BDDL of ``task``: ``base_text`` with its language, ``obj_of_interest`` and goal replaced,
    and in a layout k >= 1 the items dealt to the regions by :func:`layout_permutation`.

    Everything else that builds the scene (regions, fixtures, objects, the basket's place) is kept
    byte for byte, so in layout 0 the base task's init states restore the same scene.

    Raises:
        ValueError: the target object is not in the scene, or the scene has no basket.
    """
    objects = bddl_objects(base_text)
    if task.target not in objects:
        raise ValueError(f"{task.name}: object {task.target!r} is not in the scene of "
                         f"{task.base_task} (its objects: {objects})")
    if "basket_1" not in objects:
        raise ValueError(f"{task.name}: the scene of {task.base_task} has no basket_1")
    out = base_text
    if task.layout:
        a, b, facts = _init_placements(out)
        items = [o for o, _ in facts if o != "basket_1"]
        region = dict(facts)
        dealt = dict(zip(layout_permutation(_object_of(task.base_task), items, task.layout), items))
        init = out[a:b]
        for obj in items:  # one fact per object: its region becomes the one it is dealt
            init = init.replace(f"(On {obj} {region[obj]})", f"(On {obj} {region[dealt[obj]]})")
        out = out[:a] + init + out[b:]
    for head, body in ((":language", f"(:language {task.bddl_language})"),
                       (":obj_of_interest", f"(:obj_of_interest\n    {task.target}\n    basket_1\n  )"),
                       (":goal", f"(:goal\n    (And (In {task.target} basket_1_contain_region))\n  )")):
        a, b = _section(out, head)
        out = out[:a] + body + out[b:]
    return out


def bddl_path(benchmark: str, name: str) -> Path:
    """Where the shipped BDDL of scene task ``name`` lives."""
    return BDDL_DIR / benchmark / f"{name}.bddl"


def scene_items(base_text: str, exclude: tuple[str, ...] = ()) -> list[str]:
    """Object categories of a scene that can be put in its basket (all but the basket and ``exclude``)."""
    items = [o[:-2] for o in bddl_objects(base_text) if o.endswith("_1")]
    return [i for i in items if i != "basket" and i not in exclude]
