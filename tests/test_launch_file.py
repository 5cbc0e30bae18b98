"""The launch file's contract, checked without ros2 launch (not on PyPI, so not on this machine).

Each launch file is executed against recording stand-ins for the `launch` / `launch_ros` classes it
uses; the test then checks what it would start against the package itself: the executables exist,
every parameter it sets is one the node declares, every launch argument it reads is declared, every
topic it remaps is one policy_node uses, DDS is kept on loopback, and policy_node runs as a lifecycle
node driven by the transitions (autostart false, configure emitted at once, activate on reaching
inactive from configuring). Whether ros2 launch itself runs it can only be checked on a ROS machine.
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
        "launch.actions": ["DeclareLaunchArgument", "SetEnvironmentVariable", "EmitEvent", "LogInfo",
                           "RegisterEventHandler"],
        "launch.conditions": ["IfCondition"],
        "launch.events": ["matches_action"],
        "launch.substitutions": ["LaunchConfiguration", "PathJoinSubstitution"],
        "launch_ros.actions": ["Node", "LifecycleNode"],
        "launch_ros.event_handlers": ["OnStateTransition"],
        "launch_ros.events": [],
        "launch_ros.events.lifecycle": ["ChangeState"],
        "launch_ros.parameter_descriptions": ["ParameterValue"],
        "launch_ros.substitutions": ["FindPackageShare"],
    }
    modules = {"launch_ros": types.ModuleType("launch_ros")}
    for mod, classes in names.items():
        m = modules.setdefault(mod, types.ModuleType(mod))
        for cls in classes:
            setattr(m, cls, type(cls, (_Recorded,), {}))
    return modules


def _declared(executable: str) -> set[str]:
    if executable == "policy_node":
        from robossm_ros.nodes.params import parameters

        return {p.name for p in parameters()}
    if executable == "sim_bridge_node":
        from robossm_ros.nodes.sim_bridge_params import parameters as bridge_parameters

        return {p.name for p in bridge_parameters()}
    return set(re.findall(r'declare_parameter\("(\w+)"', (ROOT / "robossm_ros" / "nodes" / f"{executable}.py").read_text()))


def _policy_topics() -> set[str]:
    from robossm_ros.nodes.convert import wire_contract

    c = wire_contract()
    cams = {c.agentview_topic, c.wrist_topic}
    return cams | {f"{t}/compressed" for t in cams} | {c.joint_states_topic, c.action_topic, "episode"}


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
    nodes = kinds.get("Node", []) + kinds.get("LifecycleNode", [])
    for node in nodes:
        kw = node.kwargs
        assert kw["package"] == "robossm_ros"
        assert re.search(rf'"{kw["executable"]} = ', setup), f"no executable {kw['executable']} in setup.py"
        declared = _declared(kw["executable"])
        for group in kw["parameters"]:
            used.update(_configurations(group))
            if isinstance(group, dict):
                unknown = set(group) - declared
                assert not unknown, f"{path.name}: {kw['executable']} does not declare {sorted(unknown)}"
        for src, dst in kw.get("remappings", []):
            used.update(_configurations(dst))
            if kw["executable"] == "policy_node":
                assert src in _policy_topics(), f"{path.name} remaps {src!r}, which policy_node does not use"
    assert used <= arguments, f"{path.name} reads undeclared launch arguments {sorted(used - arguments)}"
    for handler in kinds.get("RegisterEventHandler", []):
        used.update(_configurations(handler.kwargs.get("condition")))
    assert used <= arguments, f"{path.name} reads undeclared launch arguments {sorted(used - arguments)}"
    executables = {n.kwargs["executable"] for n in nodes}
    assert "policy_node" in executables and executables <= {"policy_node", "sim_bridge_node"}

    # policy_node: a lifecycle node that the launch file walks through configure and activate
    from lifecycle_msgs.msg import Transition

    (policy,) = [n for n in nodes if n.kwargs["executable"] == "policy_node"]
    assert type(policy).__name__ == "LifecycleNode" and "namespace" in policy.kwargs
    assert any(isinstance(g, dict) and g.get("autostart") is False for g in policy.kwargs["parameters"])

    def targets_policy(event):
        return event.kwargs["lifecycle_node_matcher"].args == (policy,)

    configure = [e.kwargs["event"] for e in kinds["EmitEvent"]]
    assert any(targets_policy(ev) and ev.kwargs["transition_id"] == Transition.TRANSITION_CONFIGURE
               for ev in configure), f"{path.name} never asks policy_node to configure"
    (handler,) = [h.args[0] for h in kinds["RegisterEventHandler"]]
    assert handler.kwargs["target_lifecycle_node"] is policy
    assert (handler.kwargs["start_state"], handler.kwargs["goal_state"]) == ("configuring", "inactive")
    activate = [e.kwargs["event"] for e in handler.kwargs["entities"] if type(e).__name__ == "EmitEvent"]
    assert [ev.kwargs["transition_id"] for ev in activate if targets_policy(ev)] == [Transition.TRANSITION_ACTIVATE]


def test_the_launch_files_are_installed():
    assert 'glob("launch/*.py")' in (ROOT / "setup.py").read_text()
    assert {p.name for p in LAUNCH_FILES} >= {"robossm_sim.launch.py", "policy_node.launch.py"}


def test_the_simulated_loop_renders_at_the_checkpoint_s_image_size(monkeypatch):
    """The bridge is told the policy's checkpoint; its image_size argument defaults to 0 (= the checkpoint's)."""
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    path = ROOT / "launch" / "robossm_sim.launch.py"
    entities = runpy.run_path(str(path))["generate_launch_description"]().args[0]
    defaults = {e.args[0]: e.kwargs.get("default_value") for e in entities
                if type(e).__name__ == "DeclareLaunchArgument"}
    assert defaults["image_size"] == "0"
    (bridge,) = [e for e in entities if type(e).__name__ == "Node" and e.kwargs["executable"] == "sim_bridge_node"]
    (params,) = bridge.kwargs["parameters"]
    assert _configurations(params["checkpoint"]) == ["checkpoint"]
    assert _configurations(params["image_size"]) == ["image_size"]
