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
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

BDDL_DIR = Path(__file__).with_name("bddl")
_PREFIX = "OBJECT_SCENE_"
_PICK = "_pick_up_the_"
_TAIL = "_and_place_it_in_the_basket"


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

    @property
    def bddl_language(self) -> str:
        """The instruction as LIBERO-Object's BDDL files word it (``"Pick the milk and ..."``)."""
        return "Pick" + self.language[len("pick up"):]


def scene_task_name(base_task: str, item: str) -> str:
    """The name of the task "``item`` in the basket" in the scene of LIBERO-Object task ``base_task``.

    ``item`` is an object category (``"milk"``); the scene's own target gives ``base_task`` itself.

    Raises:
        ValueError: ``base_task`` is not a LIBERO-Object style "pick up the X and place it in the
            basket" name.
    """
    scene = _object_of(base_task)
    if item == scene:
        return base_task
    return f"{_PREFIX}{scene.upper()}{_PICK}{item}{_TAIL}"


def _object_of(task: str) -> str:
    m = re.fullmatch(r"pick_up_the_(?P<obj>[a-z_]+?)_and_place_it_in_the_basket", task)
    if not m:
        raise ValueError(f"{task!r} is not a LIBERO-Object task name (pick_up_the_<item>_and_place_it_"
                         f"in_the_basket)")
    return m.group("obj")


def parse_scene_task(name: str) -> SceneTask | None:
    """The scene task called ``name``, or None when the name is not of the scene-task form."""
    m = re.fullmatch(rf"{_PREFIX}(?P<scene>[A-Z_]+?){_PICK}(?P<item>[a-z_]+?){_TAIL}", name)
    if not m:
        return None
    scene, item = m.group("scene").lower(), m.group("item")
    return SceneTask(name=name, base_task=f"pick_up_the_{scene}{_TAIL}", target=f"{item}_1",
                     language=f"pick up the {item.replace('_', ' ')} and place it in the basket")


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


def derive_bddl(base_text: str, task: SceneTask) -> str:
    """The BDDL of ``task``: ``base_text`` with its language, ``obj_of_interest`` and goal replaced.

    Everything that builds the scene (regions, fixtures, objects, init placement) is kept byte for
    byte, so the base task's init states restore the same scene.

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
