"""policy_node's parameter checks (pure, no ROS): values, prompt_bags forms, and reasons that name things."""
import pytest

from robossm_ros.nodes.params import bag_list, parameters, request_problem, validate_parameter

DECLARED = {"gamma": ("DOUBLE", False), "mode": ("STRING", True), "prompt_bags": (None, False),
            "record_max_steps": ("INTEGER", False), "control_rate_hz": ("DOUBLE", False)}


def test_bag_list_accepts_every_way_to_write_an_empty_or_single_list():
    assert bag_list(None) == [] and bag_list([]) == [] and bag_list(b"") == [] and bag_list(()) == []
    assert bag_list("a/bag") == ["a/bag"] and bag_list(["a", "b"]) == ["a", "b"] and bag_list([""]) == []
    with pytest.raises(ValueError, match="prompt_bags must be a list of strings"):
        bag_list([1, 2])
    with pytest.raises(ValueError, match="prompt_bags must be a list of strings"):
        bag_list(3.5)


def test_values_out_of_a_sane_range_are_refused():
    assert "control_rate_hz must be in [1, 1000] Hz, got 0.001" in validate_parameter("control_rate_hz", 0.001)
    assert validate_parameter("control_rate_hz", 20.0) is None
    assert "diagnostics_period_s" in validate_parameter("diagnostics_period_s", 0.0)
    assert "record_max_steps" in validate_parameter("record_max_steps", True)
    assert validate_parameter("prompt_bags", []) is None and "list of strings" in validate_parameter("prompt_bags", [1])


def test_request_reasons_name_the_parameter_and_what_it_expects():
    # rclpy's own: "Wrong parameter type, expected '3' got '4'"
    r = request_problem([("gamma", "STRING", "half")], DECLARED)
    assert r == "gamma must be a double (a number with a decimal point, e.g. 0.5), got a string 'half'"
    assert "(write 1.0, not 1)" in request_problem([("gamma", "INTEGER", 1)], DECLARED)
    # rclpy's own: "Invalid access to undeclared parameter(s): []"
    r = request_problem([("gama", "DOUBLE", 0.5)], DECLARED)
    assert r.startswith("policy_node has no parameter(s) ['gama']; it has: ['control_rate_hz', 'gamma'")
    assert "mode is read-only" in request_problem([("mode", "STRING", "lockstep")], DECLARED)
    assert request_problem([("prompt_bags", "BYTE_ARRAY", [])], DECLARED) is None  # `[]` untyped: fine
    r = request_problem([("control_rate_hz", "DOUBLE", 0.001), ("gamma", "DOUBLE", 2.0)], DECLARED)
    assert "control_rate_hz must be in" in r and "gamma (beta-scaling) must be in (0, 1], got 2.0" in r
    assert request_problem([("gamma", "DOUBLE", 0.5), ("record_max_steps", "INTEGER", 10)], DECLARED) is None


def test_node_parameters_name_when_they_can_change():
    from robossm_ros.nodes.params import parameters

    specs = {p.name: p for p in parameters()}
    assert specs["autostart"].when == "start" and specs["autostart"].default is True
    assert specs["checkpoint"].when == specs["wrist.transport"].when == specs["proprio_joint_names"].when == "configure"
    assert specs["prompt_bags"].when == specs["gamma"].when == "run"
    assert "agentview.crop_box" in specs and "wrist.interpolation" in specs and "wrist.reliability" in specs
    why = "read by configure; policy_node is active: deactivate and cleanup, set it, configure again"
    r = request_problem([("mode", "STRING", "lockstep")], {"mode": ("STRING", why)})
    assert r == f"mode is read-only ({why})"
    assert "wrist.transport must be one of ('raw', 'compressed')" in validate_parameter("wrist.transport", "theora")
    assert "agentview.interpolation must be one of" in validate_parameter("agentview.interpolation", "cubic")
    assert "agentview.crop_box" in validate_parameter("agentview.crop_box", [1, 2, 3])
    assert validate_parameter("agentview.crop_box", [280, 0, 720, 720]) is None
    assert "proprio_joint_names must be a list of strings" in validate_parameter("proprio_joint_names", [1, 2])


_NO_DDS = """
import sys, rclpy
def boom(*a, **k):
    raise SystemExit("rclpy.init called: --help must not start DDS")
rclpy.init = boom
from robossm_ros.nodes import {module} as m
sys.exit(m.main(["--help"]))
"""


def test_help_prints_usage_and_exits_without_starting_dds(ros_install):
    import os
    import subprocess
    import sys

    from robossm_ros.ros.launcher import resolve_executable, ros_environment

    for module, words in (("policy_node", ["usage: policy_node", "autostart", "proprio_joint_names",
                                           "wrist.transport", "~/change_state", "--params-file"]),
                          ("sim_bridge_node", ["usage: sim_bridge_node", "policy_reset_service", "--ros-args"])):
        res = subprocess.run([sys.executable, "-c", _NO_DDS.format(module=module)], capture_output=True,
                             text=True, timeout=120)
        assert res.returncode == 0, res.stderr[-2000:]
        assert all(w in res.stdout for w in words), res.stdout[:2000]
        # the installed executable, as `ros2 run robossm_ros <exe> --help`
        env = ros_environment(0, ros_install)
        exe = resolve_executable(module, env)
        res = subprocess.run([str(exe), "--help"], env=env, capture_output=True, text=True, timeout=120,
                             cwd=os.path.dirname(exe))
        assert res.returncode == 0 and res.stdout.startswith(f"usage: {module}"), res.stderr[-2000:]


def test_max_obs_age_is_finite_and_bounded():
    assert validate_parameter("max_obs_age_s", 0.5) is None
    for bad in (float("inf"), 1e300, 0.0, -1.0, float("nan")):
        assert "max_obs_age_s must be in (0, 3600] s" in validate_parameter("max_obs_age_s", bad)


def test_undeclared_overrides_are_named_with_the_nearest_parameter():
    from robossm_ros.nodes.params import undeclared_overrides

    names = [p.name for p in parameters()]
    assert undeclared_overrides(["gamma", "checkpoint"], names) is None
    warning = undeclared_overrides(["gama", "gamma", "zzz"], names, "policy_node")
    assert warning.startswith("policy_node has no parameter(s) 'gama' (did you mean 'gamma'?), 'zzz': ignored")


def test_an_override_rcl_cannot_parse_is_one_line_naming_the_parameter_and_its_type():
    from robossm_ros.nodes.params import override_parse_problem

    types = {p.name: p.type_name for p in parameters()}
    assert types["prompt_bags"] == "STRING_ARRAY" and types["gamma"] == "DOUBLE"
    rcl = ("failed to initialize rcl: Couldn't parse parameter override rule: '-p policy_node:prompt_bags:=[a,1]'. "
           "Error: Sequence should be of same type. Value type 'integer' do not belong at line_num 1, at "
           "/project/src/parse.c:350, at /project/src/rcl/arguments.c:352")
    msg = override_parse_problem(rcl, types)
    assert msg.startswith("cannot parse the parameter override 'policy_node:prompt_bags:=[a,1]' (Sequence should be of "
                          "same type. Value type 'integer' do not belong): prompt_bags must be a list of strings"), msg
    assert "\n" not in msg and "parse.c" not in msg
    assert override_parse_problem("failed to initialize rcl: bad, at /x.c:1", types) == \
        "cannot parse the ROS arguments: failed to initialize rcl: bad"
