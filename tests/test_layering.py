"""The layers of the package, and arrows that run one way between them.

- core: ``models``, ``data``, ``sim``, ``train``, ``eval`` and the top-level helpers: imports only the core;
- ROS side: ``nodes`` (the executables and their pure helpers) may import the core; ``ros`` (the harness
  that runs the nodes from outside) the core and ``nodes``;
- entry points: ``cli`` and ``bench`` may import anything.

Every module is parsed (not imported), so an import inside a function counts as much as one at the top,
and so does ``importlib.import_module("...")`` with a literal name.
"""
from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "robossm_ros"

LAYERS = {
    "core": {"__init__", "config", "models", "data", "sim", "train", "eval", "jsonl", "resources", "workers"},
    "nodes": {"nodes"},
    "ros": {"ros"},
    "entry": {"cli", "bench"},
}
MAY_IMPORT = {
    "core": {"core"},
    "nodes": {"core", "nodes"},
    "ros": {"core", "nodes", "ros"},
    "entry": {"core", "nodes", "ros", "entry"},
}
# (importer, imported) -> why it is still there; an entry that no longer occurs fails the test (remove it)
KNOWN: dict[tuple[str, str], str] = {}


def layer_of(module: str) -> str | None:
    """The layer of a module of the package (None: a module no layer claims)."""
    parts = module.split(".")
    part = parts[1] if len(parts) > 1 else "__init__"
    return next((name for name, members in LAYERS.items() if part in members), None)


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """Every module of the package that ``tree`` imports, wherever the import sits."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join(pkg + ([base] if base else []))
            for alias in node.names:  # `from robossm_ros import nodes` imports robossm_ros.nodes
                sub = f"{base}.{alias.name}"
                out.add(sub if sub in known else base)
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                   or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__")))):
            out.add(node.args[0].value)
    return {m for m in out if m == PACKAGE or m.startswith(PACKAGE + ".")}


def arrows(root: Path) -> tuple[list[str], set[tuple[str, str]]]:
    """(problems, the (importer, imported) pairs that break a rule) of the package under ``root``."""
    files = sorted((root / PACKAGE).rglob("*.py"))
    known = {module_name(p, root) for p in files}
    problems, wrong = [], set()
    for path in files:
        module = module_name(path, root)
        src = layer_of(module)
        if src is None:
            problems.append(f"{path.relative_to(root)}: in no layer (add it to LAYERS in {Path(__file__).name})")
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for target in sorted(imported(tree, module, path.name == "__init__.py", known)):
            dst = layer_of(target)
            if dst is not None and dst not in MAY_IMPORT[src]:
                wrong.add((module, target))
    return problems, wrong


def test_arrows_run_one_way():
    problems, wrong = arrows(ROOT)
    unexplained = sorted(wrong - set(KNOWN))
    problems += [f"{a} ({layer_of(a)}) imports {b} ({layer_of(b)})" for a, b in unexplained]
    problems += [f"KNOWN lists {a} -> {b}, which no longer occurs: remove it" for a, b in sorted(set(KNOWN) - wrong)]
    assert not problems, "\n".join(problems)


def test_the_nodes_do_not_import_the_evaluation():
    """A node serves; it needs the observation/action contract (``data.policy_io``), never ``eval``."""
    files = sorted((ROOT / PACKAGE).rglob("*.py"))
    known = {module_name(p, ROOT) for p in files}
    found = []
    for path in sorted((ROOT / PACKAGE / "nodes").rglob("*.py")):
        module = module_name(path, ROOT)
        tree = ast.parse(path.read_text(), filename=str(path))
        found += [f"{module} imports {t}" for t in sorted(imported(tree, module, path.name == "__init__.py", known))
                  if t == f"{PACKAGE}.eval" or t.startswith(f"{PACKAGE}.eval.")]
    assert not found, "\n".join(found)


def test_importing_the_nodes_loads_no_evaluation_module():
    """The same as Python sees it: every module of ``nodes`` imported in a fresh interpreter leaves no module
    of ``eval`` in sys.modules, so no core module a node imports brings the evaluation along either."""
    names = sorted(module_name(p, ROOT) for p in (ROOT / PACKAGE / "nodes").rglob("*.py"))
    code = ("import importlib, sys\n"
            f"for name in {names!r}:\n"
            "    importlib.import_module(name)\n"
            f"print(sorted(m for m in sys.modules if m == '{PACKAGE}.eval' or m.startswith('{PACKAGE}.eval.')))\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    # generous: the imports load torch, rclpy and the simulator wrapper, slow on a loaded machine
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().splitlines()[-1] == "[]", res.stdout[-2000:]


def test_the_check_sees_every_kind_of_import(tmp_path):
    """It must be able to fail: a small package with one wrong arrow of each kind."""
    files = {
        "__init__.py": "",
        "nodes/__init__.py": "", "nodes/spin.py": "from ..ros import launcher\n",
        "ros/__init__.py": "", "ros/launcher.py": "from robossm_ros.nodes import spin\n",
        "eval/__init__.py": "",
        "eval/cli.py": "def main():\n    from robossm_ros.ros.launcher import Launcher\n",
        "eval/runner.py": "import robossm_ros.nodes.spin\n",
        "data/__init__.py": "",
        "data/cli.py": "import importlib\n\ndef play():\n    importlib.import_module('robossm_ros.nodes.spin')\n",
        "sim/__init__.py": "from robossm_ros import ros\n",
        "cli.py": "from robossm_ros.ros import launcher\nfrom robossm_ros.eval import cli\n",
        "stray.py": "",
    }
    for name, text in files.items():
        path = tmp_path / PACKAGE / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    problems, wrong = arrows(tmp_path)
    assert wrong == {
        ("robossm_ros.nodes.spin", "robossm_ros.ros.launcher"),  # relative, nodes -> ros
        ("robossm_ros.eval.cli", "robossm_ros.ros.launcher"),  # inside a function
        ("robossm_ros.eval.runner", "robossm_ros.nodes.spin"),
        ("robossm_ros.data.cli", "robossm_ros.nodes.spin"),  # by name
        ("robossm_ros.sim", "robossm_ros.ros"),  # a subpackage imported from its parent
    }
    assert problems == [f"{Path(PACKAGE) / 'stray.py'}: in no layer (add it to LAYERS in test_layering.py)"]
