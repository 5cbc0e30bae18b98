"""ament_python package for robossm_ros.

`colcon build` installs the console scripts into lib/robossm_ros/ (see setup.cfg), where
`ros2 run robossm_ros <executable>` looks for them, and the package data (message specs, task
suites, launch files, example parameters) into share/robossm_ros/.
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "robossm_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests", "tests.*"]),
    # the shipped checkpoint (safetensors + JSON) travels with the package: ros2 run users have it too
    package_data={PACKAGE: ["sim/*.yaml", "sim/bddl/*/*.bddl", "pretrained/*/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/msg_specs", glob("msg_specs/*")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="robossm_ros maintainers",
    maintainer_email="maintainers@robossm-ros.invalid",
    description="In-context imitation learning with Longhorn state-space policies over ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "robossm = robossm_ros.cli:main",
            "policy_node = robossm_ros.nodes.policy_node:main",
            "sim_bridge_node = robossm_ros.nodes.sim_bridge_node:main",
            "bag_player = robossm_ros.nodes.bag_player:main",
        ],
    },
)
