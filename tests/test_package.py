"""Package-level checks: the ROS-free core, the CLI, the ament_python layout."""
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CORE_MODULES = [
    "robossm_ros", "robossm_ros.cli", "robossm_ros.resources", "robossm_ros.data.episode",
    "robossm_ros.models.policy", "robossm_ros.models.checkpoint", "robossm_ros.data.bag_format",
    "robossm_ros.data.bag_integrity", "robossm_ros.data.bag_write", "robossm_ros.data.bag_messages",
    "robossm_ros.data.bag_read", "robossm_ros.data.bag_discovery", "robossm_ros.data.bag_summary",
    "robossm_ros.sim.libero_env", "robossm_ros.sim.suites", "robossm_ros.sim.episode_runner",
]


def test_core_does_not_import_rclpy():
    code = (
        "import importlib, sys\n"
        f"for m in {CORE_MODULES!r}:\n"
        "    importlib.import_module(m)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('rclpy', 'sensor_msgs', 'std_msgs', 'std_srvs', 'geometry_msgs', 'diagnostic_msgs'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_only_the_ros_side_imports_ros():
    """rclpy and the message packages: only in nodes/ (the executables) and ros/ (the harness)."""
    ros = ("import rclpy", "from rclpy", "import sensor_msgs", "from sensor_msgs", "from std_msgs",
           "import std_msgs", "from std_srvs", "from diagnostic_msgs", "from geometry_msgs")
    offenders = []
    for path in (ROOT / "robossm_ros").rglob("*.py"):
        if path.relative_to(ROOT / "robossm_ros").parts[0] in ("nodes", "ros"):
            continue
        for line in path.read_text().splitlines():
            if line.strip().startswith(ros):
                offenders.append(f"{path.relative_to(ROOT)}: {line.strip()}")
    assert not offenders, offenders


def test_package_xml_format3_and_exec_depends():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "robossm_ros"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "std_msgs", "geometry_msgs", "std_srvs"} <= deps
    assert root.find("export/build_type").text == "ament_python"
    assert (ROOT / "resource" / "robossm_ros").is_file()


def test_cli_lists_groups():
    out = subprocess.run([sys.executable, "-m", "robossm_ros.cli", "--help"], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout
    for group in ("bench", "demos", "bags", "train", "eval"):
        assert group in out


def test_cli_without_subcommand_fails():
    r = subprocess.run([sys.executable, "-m", "robossm_ros.cli"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2


def test_installed_executables_resolve_like_ros2_run():
    """`ros2 run robossm_ros X` runs <prefix of robossm_ros>/lib/robossm_ros/X; check that lookup."""
    import os

    import pytest
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    if "AMENT_PREFIX_PATH" not in os.environ:
        pytest.skip("AMENT_PREFIX_PATH unset: source .ci/env.sh after colcon build")
    try:
        prefix = Path(get_package_prefix("robossm_ros"))
    except PackageNotFoundError:
        pytest.fail("robossm_ros not in the ament index: run `colcon build --base-paths .` first")
    for exe in ("robossm", "policy_node", "sim_bridge_node"):
        assert os.access(prefix / "lib" / "robossm_ros" / exe, os.X_OK), exe
    out = subprocess.run([str(prefix / "lib" / "robossm_ros" / "robossm"), "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "bench" in out


def test_example_node_parameters_match_the_declared_ones():
    """config/policy_node.yaml documents exactly the parameters policy_node declares, with their defaults;
    the control rate and the proprio joint names only in a comment, since their defaults live elsewhere
    (the wire contract, msg_specs; the checkpoint's names)."""
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[1]
    from robossm_ros.nodes.params import parameters

    text = (root / "config" / "policy_node.yaml").read_text()
    example = yaml.safe_load(text)["policy_node"]["ros__parameters"]
    flat = {f"{k}.{sub}" if isinstance(v, dict) else k for k, v in example.items()
            for sub in (v if isinstance(v, dict) else [None])}
    from_contract = {"control_rate_hz", "proprio_joint_names"}
    declared = {p.name for p in parameters()}
    assert flat == declared - from_contract
    assert all(f"# {name} " in text for name in from_contract)
    for p in parameters():  # and with the declared defaults
        if p.name in from_contract:
            continue
        value = example[p.name.split(".")[0]][p.name.split(".")[1]] if "." in p.name else example[p.name]
        if p.name not in ("checkpoint", "prompt_bags"):  # placeholders to replace
            assert value == p.default, (p.name, value, p.default)



def test_ci_runs_exactly_the_readme_commands():
    """The README's quick-start commands (set-up + main job, tests) are what .ci/run executes."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    block = readme.split("## Quick start", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    ci = [ln.strip() for ln in (root / ".ci" / "run").read_text().splitlines()
          if ln.strip() and not ln.strip().startswith("#")]
    assert len(commands) == 2 and all(c in ci for c in commands), (commands, ci)
