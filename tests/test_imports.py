"""Imports of the package sit at the top of each module; one inside a function says why.

An import of ``robossm_ros`` inside a function (a statement, or ``importlib.import_module`` of a literal
name) hides a dependency from the reader of the module's head and fails only when that function first
runs: two ``policy_node`` bugs came from such imports. One may stay where an optional heavy dependency
is the reason (rclpy outside ``nodes``, LIBERO, the language model) or where importing it is what the
function measures; it then says so in a comment starting ``# deferred:`` on its own line or the line
just above. Every module is parsed, not imported.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "robossm_ros"
MARK = "# deferred:"

# files that still hold unannotated inner imports -> why; a file that no longer does fails the test (remove it)
UNMOVED: dict[str, str] = {}


def _is_import(node: ast.AST) -> bool:
    """An import statement, or ``importlib.import_module("...")`` / ``__import__("...")`` of a literal name."""
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        return True
    return (isinstance(node, ast.Call) and bool(node.args) and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and ((isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                 or (isinstance(node.func, ast.Name) and node.func.id in ("import_module", "__import__"))))


def _is_internal(node: ast.AST) -> bool:
    if isinstance(node, ast.ImportFrom):
        return node.level > 0 or (node.module or "").split(".")[0] == PACKAGE
    if isinstance(node, ast.Import):
        return any(alias.name.split(".")[0] == PACKAGE for alias in node.names)
    return node.args[0].value.split(".")[0] == PACKAGE


def _inner_imports(tree: ast.AST):
    """Every import inside a function body (at any depth), wherever the function sits."""
    for func in ast.walk(tree):
        if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for stmt in func.body:
                yield from (n for n in ast.walk(stmt) if _is_import(n))


def unexplained(root: Path) -> dict[str, list[str]]:
    """``{file: ["line: statement", ...]}``: the package's inner imports without a ``# deferred:`` reason."""
    out: dict[str, list[str]] = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()
        seen = set()  # a nested function's imports are walked from each enclosing function too
        nodes = sorted(_inner_imports(ast.parse(text, filename=str(path))), key=lambda n: n.lineno)
        for node in nodes:
            if node.lineno in seen or not _is_internal(node):
                continue
            seen.add(node.lineno)
            above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""  # a comment line of its own
            own = lines[node.lineno - 1: node.end_lineno]  # or a comment on the statement's lines
            if not above.startswith(MARK) and not any(MARK in line for line in own):
                out.setdefault(path.relative_to(root).as_posix(), []).append(
                    f"{node.lineno}: {lines[node.lineno - 1].strip()}")
    return out


def test_inner_imports_of_the_package_say_why():
    found = unexplained(ROOT)
    problems = [f"{f}:{where}" for f, hits in found.items() if f not in UNMOVED for where in hits]
    problems += [f"UNMOVED lists {f}, which has no unexplained inner import left: remove it"
                 for f in sorted(set(UNMOVED) - set(found))]
    assert not problems, (f"an import of {PACKAGE} inside a function: move it to the top of the module, or "
                          f"say why it is deferred ('{MARK} ...' on its line or the line above)\n"
                          + "\n".join(problems))


def test_the_check_sees_an_unexplained_inner_import(tmp_path):
    """It must be able to fail: each kind of inner import, with and without its reason."""
    pkg = tmp_path / PACKAGE
    pkg.mkdir()
    (pkg / "mod.py").write_text(
        "import json\n"
        "from robossm_ros import top  # at the top: fine\n"
        "\n"
        "def f():\n"
        "    import numpy as np\n"  # not the package's: not this check's business
        "    from robossm_ros.data import episode\n"  # 6: flagged
        "    from . import sibling\n"  # 7: relative, flagged
        "    # deferred: LIBERO only when an env is built\n"
        "    from robossm_ros.sim import libero_env\n"
        "    import robossm_ros.models.language  # deferred: the language model\n"
        "\n"
        "class C:\n"
        "    def m(self):\n"
        "        if True:\n"
        "            import robossm_ros.nodes.convert\n"  # 15: in a method, nested block: flagged
        "        def inner():\n"
        "            from robossm_ros.eval import (\n"  # 17: flagged once, though two functions enclose it
        "                runner,\n"
        "            )\n"
        "            from robossm_ros.eval import (  # deferred: a reason on the statement's first line\n"
        "                swap,\n"
        "            )\n"
        "\n"
        "def by_name(importlib):\n"
        "    return importlib.import_module('robossm_ros.nodes.bag_player')\n"  # 25: by name, flagged
        "\n"
        "def by_name_why(importlib):\n"
        "    return importlib.import_module('robossm_ros.nodes.bag_player')  # deferred: imports rclpy\n"
    )
    assert unexplained(tmp_path) == {f"{PACKAGE}/mod.py": [
        "6: from robossm_ros.data import episode",
        "7: from . import sibling",
        "15: import robossm_ros.nodes.convert",
        "17: from robossm_ros.eval import (",
        "25: return importlib.import_module('robossm_ros.nodes.bag_player')",
    ]}
