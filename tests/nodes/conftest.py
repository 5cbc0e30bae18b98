"""Fixtures of the node tests: the colcon install the tests start executables from, tiny assets.

Install location (robust on a fresh clone, where nothing is built yet): if ROBOSSM_INSTALL is set it
must be a colcon install base of this package (e.g. /work/main/install after `colcon build`) and is
used as is; otherwise the session builds the package with colcon into a temporary directory (~2 s),
so the tests always run the executables of the code under test, resolved through
ament_index_python exactly as `ros2 run` does.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def ros_install(tmp_path_factory) -> Path:
    """A colcon install base holding robossm_ros (see the module docstring)."""
    from robossm_ros.ros.launcher import package_prefix

    env_path = os.environ.get("ROBOSSM_INSTALL")
    if env_path:
        package_prefix(env_path)  # raises with a clear message if it is not an install
        return Path(env_path)
    if "install" in _BUILT:  # another directory's conftest (tests/corpus) imports this fixture too
        return _BUILT["install"]
    colcon = shutil.which("colcon", path=str(Path(sys.prefix) / "bin")) or shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon not found (pip install colcon-common-extensions) and ROBOSSM_INSTALL is unset")
    base = tmp_path_factory.mktemp("colcon")
    cmd = [colcon, "--log-base", str(base / "log"), "build", "--base-paths", str(REPO),
           "--build-base", str(base / "build"), "--install-base", str(base / "install")]
    res = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=300)
    if res.returncode != 0:
        pytest.fail(f"colcon build failed ({' '.join(cmd)}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    _warm_numba_cache(base / "install")
    _BUILT["install"] = base / "install"
    return base / "install"


_BUILT: dict[str, Path] = {}  # one colcon build per session


def _warm_numba_cache(install: Path) -> None:
    """Compile the fused Longhorn kernels of this install once (numba's on-disk cache sits beside the
    installed module), so that the nodes a session starts, often several at once, load them in well
    under a second at start-up instead of each compiling them (~15 s)."""
    from robossm_ros.ros.launcher import ros_environment

    code = ("from robossm_ros.models import longhorn_fused as f\n"
            "f.warm_up() if hasattr(f, 'warm_up') else None\n")
    # cwd: not the checkout, so that `-c` imports the installed copy whose cache the nodes use
    subprocess.run([sys.executable, "-c", code], env=ros_environment(0, install), cwd=install,
                   capture_output=True, timeout=600)  # best effort: without numba (or this module) there is nothing to warm


TINY_IMAGE = 32  # the "tiny" preset's image size


def make_tiny_checkpoint(path: Path, model_type: str = "robossm", seed: int = 0, variant: str = "icil") -> Path:
    """A real, randomly initialised tiny policy saved as a checkpoint (safetensors + JSON)."""
    import torch

    from robossm_ros.models.checkpoint import save_policy
    from robossm_ros.models.registry import build_policy
    from robossm_ros.models.icrt import ICRTConfig
    from robossm_ros.models.robossm import RoboSSMConfig

    torch.manual_seed(seed)
    config = (RoboSSMConfig if model_type == "robossm" else ICRTConfig).from_name("tiny", variant=variant)
    return save_policy(build_policy(model_type, config), path)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    return make_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny_robossm")


@pytest.fixture(scope="session")
def prompt_bags(tmp_path_factory) -> tuple[Path, Path]:
    """Two real demo bags (synthetic content) at the tiny model's image size."""
    from robossm_ros.data.bag_write import write_episode
    from robossm_ros.data.cli import synthetic_episode

    root = tmp_path_factory.mktemp("bags")
    return (write_episode(root / "demo_a", synthetic_episode(steps=15, image_size=TINY_IMAGE, seed=1)),
            write_episode(root / "demo_b", synthetic_episode(steps=12, image_size=TINY_IMAGE, seed=2)))
