"""The launch file's contract, checked without ros2 launch (not on PyPI, so not on this machine).

The launch file is executed against recording stand-ins for the `launch` / `launch_ros` classes it
uses; the test then checks what it would start against the package itself: the executables exist,
every parameter it sets is one the node declares, every launch argument it reads is declared, and
DDS is kept on loopback. Whether ros2 launch itself runs it can only be checked on a ROS machine.
"""
import re
import runpy
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted((ROOT / "launch").glob("*.launch.py"))


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_ins() -> dict[str, types.ModuleType]:
    names = {
        "launch": ["LaunchDescription"],
        "launch.actions": ["DeclareLaunchArgument", "SetEnvironmentVariable"],
        "launch.substitutions": ["LaunchConfiguration", "PathJoinSubstitution"],
        "launch_ros.actions": ["Node"],
        "launch_ros.parameter_descriptions": ["ParameterValue"],
        "launch_ros.substitutions": ["FindPackageShare"],
    }
    modules = {"launch_ros": types.ModuleType("launch_ros")}
    for mod, classes in names.items():
        m = modules.setdefault(mod, types.ModuleType(mod))
        for cls in classes:
            setattr(m, cls, type(cls, (_Recorded,), {}))
    return modules


def _declared(node_file: str) -> set[str]:
    return set(re.findall(r'declare_parameter\("(\w+)"', (ROOT / "robossm_ros" / "nodes" / node_file).read_text()))


def _configurations(value) -> list[str]:
    """Names of the LaunchConfigurations inside a parameter value (possibly wrapped)."""
    if type(value).__name__ == "LaunchConfiguration":
        return [value.args[0]]
    if isinstance(value, _Recorded):
        return [n for a in value.args for n in _configurations(a)]
    if isinstance(value, dict):
        return [n for v in value.values() for n in _configurations(v)]
    if isinstance(value, (list, tuple)):
        return [n for v in value for n in _configurations(v)]
    return []


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_starts_the_package_nodes_with_declared_parameters(path, monkeypatch):
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    description = runpy.run_path(str(path))["generate_launch_description"]()
    entities = description.args[0]
    kinds = {}
    for e in entities:
        kinds.setdefault(type(e).__name__, []).append(e)

    env = {e.args[0]: e.args[1] for e in kinds["SetEnvironmentVariable"]}
    assert env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST"

    arguments = {e.args[0] for e in kinds["DeclareLaunchArgument"]}
    setup = (ROOT / "setup.py").read_text()
    used = set()
    for node in kinds["Node"]:
        kw = node.kwargs
        assert kw["package"] == "robossm_ros"
        assert re.search(rf'"{kw["executable"]} = ', setup), f"no executable {kw['executable']} in setup.py"
        declared = _declared(f"{kw['executable']}.py")
        for group in kw["parameters"]:
            used.update(_configurations(group))
            if isinstance(group, dict):
                unknown = set(group) - declared
                assert not unknown, f"{path.name}: {kw['executable']} does not declare {sorted(unknown)}"
    assert used <= arguments, f"{path.name} reads undeclared launch arguments {sorted(used - arguments)}"
    assert {n.kwargs["executable"] for n in kinds["Node"]} == {"policy_node", "sim_bridge_node"}


def test_the_launch_file_is_installed():
    assert 'glob("launch/*.py")' in (ROOT / "setup.py").read_text()
    assert LAUNCH_FILES
