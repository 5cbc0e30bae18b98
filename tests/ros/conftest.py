"""Fixtures of the harness tests: the node tests' colcon install and tiny assets."""
from tests.nodes.conftest import prompt_bags, ros_install, tiny_checkpoint  # noqa: F401
