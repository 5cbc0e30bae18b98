"""Start the package's nodes as real processes, the way ``ros2 run`` would (ROS-free at import).

Used by ``robossm eval --over-ros``, the benchmarks and the tests, on machines without ``ros2 launch``
(on a ROS machine, launch/robossm_sim.launch.py does the same job). What it guarantees:

- DDS stays on loopback: every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
  (``ROS_LOCALHOST_ONLY`` is ignored by the PyPI wheels) and a ROS_DOMAIN_ID
  leased exclusively by this process (a lock file per id) that no other process of the host uses
  (:mod:`robossm_ros.ros.domain_users`: a domain someone else's nodes are on is skipped, or refused when
  it was asked for), so concurrent runs never cross-talk, whatever their TMPDIR;
- executables resolve through ament_index_python exactly as ``ros2 run robossm_ros <exe>`` does:
  ``get_package_prefix('robossm_ros')/lib/robossm_ros/<exe>`` on AMENT_PREFIX_PATH;
- processes stop cleanly: SIGINT (rclpy shuts down) and SIGCONT (a stopped process could not act on
  SIGINT), then SIGKILL after a grace period; Fast DDS shared-memory files they leave in /dev/shm are
  removed when no live process still maps them;
- processes never outlive the one that started them (SIGKILL or SIGTERM included): see
  :mod:`robossm_ros.workers`.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import yaml

from robossm_ros.nodes.discovery import DISCOVERY_RANGE_VAR
from robossm_ros.ros.domain_users import check_domain_free, participants_on_host
from robossm_ros.workers import PARENT_PID_VAR, pdeathsig_preexec

PACKAGE = "robossm_ros"
# ROS 2 domain ids that map to valid UDP ports on every platform are 0-101 (and 215-232); 0 is
# everybody's default, so leases come from 1-101.
DOMAIN_IDS = range(1, 102)
_LOCK_DIR = Path(tempfile.gettempdir()) / "robossm_ros_domains"
_SHM = Path("/dev/shm")


# ------------------------------------------------------------------------------------ domain ids
class DomainLease:
    """An exclusive ROS_DOMAIN_ID for as long as this object (and its process) lives.

    Leased means: this process holds the id's lock file, and no other process of the host has a DDS
    participant on it (:func:`~robossm_ros.ros.domain_users.participants_on_host`; the lock files only
    see runs that share this TMPDIR).

    Args:
        domain_id: a specific id to lease (refused if taken); default: a free one from :data:`DOMAIN_IDS`
            (ids in use are skipped).

    Raises:
        DomainInUse (robossm_ros.ros.domain_users): the requested id has other participants (named).
        RuntimeError: the requested id is leased by another run, or every id is taken.
    """

    def __init__(self, domain_id: int | None = None):
        _LOCK_DIR.mkdir(parents=True, exist_ok=True)
        self._fd = None
        if domain_id is not None:
            if not self._lock(domain_id):
                raise RuntimeError(f"no free ROS_DOMAIN_ID among [{domain_id}]: it is leased by another run on "
                                   f"this machine (lock file {_LOCK_DIR / f'{domain_id}.lock'})")
            try:
                check_domain_free(domain_id)
            except BaseException:  # DomainInUse, or the check itself failed: the lock is given back
                self.release()
                raise
            return
        busy = 0
        for i in random.sample(list(DOMAIN_IDS), len(DOMAIN_IDS)):
            if not self._lock(i):
                continue
            if participants_on_host(i):  # someone else's nodes, whose runs lock elsewhere (or not at all)
                busy += 1
                self.release()
                continue
            return
        raise RuntimeError(f"no free ROS_DOMAIN_ID among ids {min(DOMAIN_IDS)}-{max(DOMAIN_IDS)} ({busy} in use by "
                           f"processes that hold no lease; leases are lock files in {_LOCK_DIR})")

    def _lock(self, domain_id: int) -> bool:
        fd = os.open(_LOCK_DIR / f"{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        self.domain_id, self._fd = int(domain_id), fd
        return True

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


# ------------------------------------------------------------------------------------ environment
def package_prefix(install: str | Path) -> Path:
    """The package prefix inside a colcon install base (``<install>/robossm_ros``) or the prefix itself.

    Raises:
        FileNotFoundError: neither holds ``lib/robossm_ros``, naming what was looked at.
    """
    install = Path(install).expanduser().resolve()
    for cand in (install / PACKAGE, install):
        if (cand / "lib" / PACKAGE).is_dir():
            return cand
    raise FileNotFoundError(f"{install}: not a colcon install of {PACKAGE} (no {PACKAGE}/lib/{PACKAGE}/ "
                            f"or lib/{PACKAGE}/ inside); build it with `colcon build --install-base {install}`")


def default_install() -> Path | None:
    """$ROBOSSM_INSTALL, else ./install if it holds the package, else None (use AMENT_PREFIX_PATH)."""
    env = os.environ.get("ROBOSSM_INSTALL")
    if env:
        return Path(env)
    here = Path.cwd() / "install"
    return here if (here / PACKAGE / "lib" / PACKAGE).is_dir() else None


def ros_environment(domain_id: int, install: str | Path | None = None,
                    base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for node processes: loopback discovery, the domain, the package on the paths.

    Args:
        domain_id: ROS_DOMAIN_ID for the processes.
        install: a colcon install base (or package prefix) to put first on AMENT_PREFIX_PATH and
            PYTHONPATH, as sourcing its setup.bash would; None: rely on the current paths.
        base: environment to start from (default os.environ).
    """
    env = dict(os.environ if base is None else base)
    env[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # ignored by these wheels, and rcl warns when both are set
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"  # node logs reach the log file as they happen
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    pypaths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    # The ros-* wheels register their packages under the venv's share/ament_index but do not put
    # the venv on AMENT_PREFIX_PATH; ament_index_python needs it there.
    if sys.prefix not in prefixes:
        prefixes.append(sys.prefix)
    if install is not None:
        prefix = package_prefix(install)
        prefixes.insert(0, str(prefix))
        site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
        pypaths.insert(0, str(site))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(dict.fromkeys(prefixes))
    if pypaths:
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(pypaths))
    return env


@contextlib.contextmanager
def _environ(env: dict[str, str]):
    saved = os.environ.get("AMENT_PREFIX_PATH")
    os.environ["AMENT_PREFIX_PATH"] = env.get("AMENT_PREFIX_PATH", "")
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("AMENT_PREFIX_PATH", None)
        else:
            os.environ["AMENT_PREFIX_PATH"] = saved


def resolve_executable(name: str, env: dict[str, str] | None = None) -> Path:
    """Path of ``ros2 run robossm_ros <name>``: ament_index's package prefix + lib/robossm_ros/<name>.

    Raises:
        FileNotFoundError: the package is not on AMENT_PREFIX_PATH, or it has no such executable
            (lists the executables it has).
    """
    # a ROS package, imported here so that the launcher (and `robossm --help`) loads without one
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    env = env if env is not None else dict(os.environ)
    with _environ(env):
        try:
            prefix = Path(get_package_prefix(PACKAGE))
        except PackageNotFoundError as exc:
            raise FileNotFoundError(f"package {PACKAGE!r} not found on AMENT_PREFIX_PATH="
                                    f"{env.get('AMENT_PREFIX_PATH', '')!r}; build it with colcon and pass "
                                    f"its install directory (ROBOSSM_INSTALL)") from exc
    exe = prefix / "lib" / PACKAGE / name
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        have = sorted(p.name for p in (prefix / "lib" / PACKAGE).glob("*")) if (prefix / "lib" / PACKAGE).is_dir() else []
        raise FileNotFoundError(f"{exe}: no executable {name!r} in package {PACKAGE} (has: {have})")
    return exe


def ros_args(node_name: str | None = None, params: dict[str, Any] | None = None,
             params_file: str | Path | None = None, remaps: dict[str, str] | None = None,
             log_level: str | None = None) -> list[str]:
    """The ``--ros-args ...`` part of a node command line."""
    out = ["--ros-args"]
    if node_name:
        out += ["-r", f"__node:={node_name}"]
    for src, dst in (remaps or {}).items():
        out += ["-r", f"{src}:={dst}"]
    if params_file:
        out += ["--params-file", str(params_file)]
    for k, v in (params or {}).items():
        out += ["-p", f"{k}:={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...').strip()}"]
    if log_level:
        out += ["--log-level", log_level]
    return out


def write_params_file(path: str | Path, node_name: str, params: dict[str, Any]) -> Path:
    """Write a ROS 2 parameters YAML (``node: ros__parameters: {...}``) and return its path."""
    path = Path(path)
    path.write_text(yaml.safe_dump({node_name: {"ros__parameters": params}}, sort_keys=False))
    return path


# ------------------------------------------------------------------------------------ processes
def _shm_entries() -> set[str]:
    try:
        return {p.name for p in _SHM.iterdir() if "fastdds" in p.name}
    except OSError:
        return set()


def _shm_in_use() -> set[str]:
    """Names of /dev/shm files some live process maps or holds open."""
    used = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    used.add(line.rsplit("/dev/shm/", 1)[1].split(" ")[0])
        with contextlib.suppress(OSError):
            for fd in (proc / "fd").iterdir():
                with contextlib.suppress(OSError):
                    target = os.readlink(fd)
                    if target.startswith("/dev/shm/"):
                        used.add(target[len("/dev/shm/"):])
    return used


def clean_shm(created: set[str]) -> list[str]:
    """Remove the Fast DDS files among ``created`` that no live process uses; return their names."""
    if not created:
        return []
    used = _shm_in_use()
    removed = []
    for name in sorted(created - used):
        with contextlib.suppress(OSError):
            (_SHM / name).unlink()
            removed.append(name)
    return removed


class NodeProcess:
    """One node process with its log file.

    Args:
        cmd: the full command line.
        env: its environment (see :func:`ros_environment`).
        log_path: file receiving stdout and stderr.
        name: for messages.
    """

    def __init__(self, cmd: list[str], env: dict[str, str], log_path: str | Path, name: str):
        self.cmd, self.name, self.log_path = list(cmd), name, Path(log_path)
        self._log = open(self.log_path, "ab")
        # The node must not outlive this process (a SIGKILLed evaluation left both nodes running under
        # PID 1): the kernel sends it SIGTERM when we die (tied to the forking thread, so only from the
        # main thread), and spin_node watches $ROBOSSM_PARENT_PID as well.
        env = {**env, PARENT_PID_VAR: str(os.getpid())}
        preexec = pdeathsig_preexec() if threading.current_thread() is threading.main_thread() else None
        # Own session: a Ctrl-C meant for the parent does not reach the node twice, and stop() can
        # signal the whole group.
        self.proc = subprocess.Popen(self.cmd, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=preexec)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self, tail: int = 4000) -> str:
        """Last ``tail`` characters of the node's output."""
        if not self._log.closed:
            self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")[-tail:]
        except OSError:
            return ""

    def stop(self, grace_s: float = 8.0) -> int:
        """SIGINT (and SIGCONT), wait up to ``grace_s``, then SIGKILL; return the exit code."""
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
                os.killpg(self.proc.pid, signal.SIGCONT)  # a stopped (stalled) process acts on SIGINT only now
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return int(self.proc.returncode)


class Launcher:
    """Starts nodes on a leased domain, stops them all on exit, and cleans their /dev/shm files.

    Args:
        install: colcon install base holding the package (default: :func:`default_install`).
        log_dir: where node logs go (default: a new temporary directory).
        domain_id: a specific domain id (default: a free leased one); see :class:`DomainLease`.

    Example::

        with Launcher() as launch:
            bridge = launch.start("sim_bridge_node", params={"task": "..."})
            os.environ.update(launch.env)  # this process's own rclpy joins the same domain
    """

    def __init__(self, install: str | Path | None = None, log_dir: str | Path | None = None,
                 domain_id: int | None = None):
        self.lease = DomainLease(domain_id)
        self.install = install if install is not None else default_install()
        self.env = ros_environment(self.lease.domain_id, self.install)
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="robossm_nodes_"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.processes: list[NodeProcess] = []
        self._shm_before = _shm_entries()

    @property
    def domain_id(self) -> int:
        return self.lease.domain_id

    def start(self, executable: str, node_name: str | None = None, params: dict[str, Any] | None = None,
              remaps: dict[str, str] | None = None, extra_args: list[str] | None = None,
              log_level: str | None = None) -> NodeProcess:
        """Start ``ros2 run robossm_ros <executable>`` with parameters (written to a params file).

        Raises:
            FileNotFoundError: the executable cannot be resolved (see :func:`resolve_executable`).
        """
        exe = resolve_executable(executable, self.env)
        name = node_name or executable
        tag = f"{name}_{len(self.processes)}"
        args = list(extra_args or [])
        pfile = None
        if params:
            # A params file keeps lists and paths with odd characters intact ('-p' needs YAML quoting).
            pfile = write_params_file(self.log_dir / f"{tag}.params.yaml", "/**", params)
        args += ros_args(node_name, params_file=pfile, remaps=remaps, log_level=log_level)
        proc = NodeProcess([str(exe), *args], self.env, self.log_dir / f"{tag}.log", name)
        self.processes.append(proc)
        return proc

    def stop_all(self, grace_s: float = 8.0) -> dict[str, int]:
        """Stop every started process (newest first); return name -> exit code."""
        codes = {}
        for p in reversed(self.processes):
            codes[p.name] = p.stop(grace_s)
        self.processes.clear()
        clean_shm(_shm_entries() - self._shm_before)
        return codes

    def close(self) -> None:
        try:
            self.stop_all()
        finally:
            self.lease.release()

    def __enter__(self) -> "Launcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

