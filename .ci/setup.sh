#!/usr/bin/env bash
# Set up robossm_ros on a fresh Debian 12 machine: system packages, a venv with pinned Python
# packages, and a colcon build of the ROS 2 package. Idempotent: re-running only fills in what is
# missing. Usage (from the repository root):  bash .ci/setup.sh
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
APT_PKGS="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 g++ strace"  # g++: pip builds meshoptimizer (render_detail fast); strace: a test reads where the DDP rendezvous sends
missing=$(for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || echo "$p"; done)
if [ -n "$missing" ]; then
  echo "[setup] apt: installing $missing"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || { echo "[setup] creating .venv"; "$PY" -m venv .venv; }
echo "[setup] pip: installing pinned requirements (constraints.txt)"
.venv/bin/pip install -q --disable-pip-version-check -r requirements.txt -c constraints.txt 2>&1 \
  | grep -v "^WARNING: Location" || true
.venv/bin/python -c "import torch, rclpy, libero, rosbags, meshoptimizer" \
  || { echo "[setup] ERROR: core imports failed after pip install" >&2; exit 1; }
.venv/bin/pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e . 2>&1 \
  | grep -v "^WARNING: Location" || true

echo "[setup] colcon build -> install/"
# shellcheck disable=SC1091
. .venv/bin/activate
mkdir -p log
colcon build --base-paths . >/dev/null 2>log/colcon_stderr.txt || colcon build --base-paths .
echo "[setup] done: source .ci/env.sh to use ros2-style executables (install/robossm_ros/lib/robossm_ros/)"
