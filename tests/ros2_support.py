"""Shared helpers for the ROS 2 / DDS tests: loopback environment, processes, teardown."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import clusterspace
from clusterspace.io.ros2.config import dds_environment, loopback_config_path
from signals_helpers import sigint_default

SRC = Path(clusterspace.__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / "ros2_scripts"
_domains = itertools.count()


def fresh_domain() -> int:
    """A DDS domain id unlikely to be used by another test run on this machine.

    Each pytest-xdist worker (``PYTEST_XDIST_WORKER`` = ``gw0`` .. ``gw3``) draws from its own
    30 ids in 100-219, so tests running at once in one suite never share a domain.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    slot = int(worker[2:]) % 4 if worker[2:].isdigit() else 0
    return 100 + 30 * slot + (os.getpid() * 7 + next(_domains)) % 30


def loopback_env() -> dict[str, str]:
    """The environment every test process gets: loopback DDS config and our ``src``."""
    env = dds_environment(base={k: v for k, v in os.environ.items() if k != "CYCLONEDDS_URI"},
                          config=loopback_config_path())
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Procs:
    """Start processes in their own process groups; stop every one of them on exit."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], log: Path, **kw) -> subprocess.Popen:
        return self.start_cmd([sys.executable, *args], log, loopback_env(), **kw)

    def start_cmd(self, cmd: list[str], log: Path, env: dict[str, str], **kw) -> subprocess.Popen:
        """Start ``cmd`` in a process group of its own, output to ``log``."""
        fh = open(log, "w")
        p = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                             start_new_session=True, preexec_fn=sigint_default, **kw)
        p._log_handle = fh  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
        p._log_handle.close()  # type: ignore[attr-defined]
        return p.returncode

    def close(self) -> None:
        for p in reversed(self.procs):
            self.stop(p)


def wait_for(predicate, timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


# ----------------------------------------------------------------------------- real ROS 2
# The ROS 2 side of the interoperability tests: rclpy 9.1.2 with its default middleware,
# rmw_fastrtps_cpp (Fast DDS 3.2.3), from the package index's ROS wheels, in a virtualenv of
# its own (ROS's Python packages must not meet clusterspace's). Built on first use, cached
# under ~/.cache/clusterspace keyed by the requirements, shared by concurrent test runs.
RCLPY_REQUIREMENTS = (
    "ros-rclpy[fastrtps]==9.1.2",
    "ros-rmw-fastrtps-cpp==9.3.3",
    "ros-geometry-msgs==5.5.1",
    "ros-nav-msgs==5.5.1",
    "ros-sensor-msgs==5.5.1",
    "ros-std-msgs==5.5.1",
    "ros-rmw-dds-common==4.0.0",
)
_NETWORK_ERRORS = ("NewConnectionError", "Temporary failure in name resolution",
                   "Network is unreachable", "Max retries exceeded", "ConnectTimeoutError",
                   "No matching distribution found", "Could not find a version")


def _rclpy_venv_dir() -> Path:
    import hashlib

    key = hashlib.sha256(("\n".join(RCLPY_REQUIREMENTS) + sys.version).encode()).hexdigest()
    root = Path(os.environ.get("CLUSTERSPACE_CACHE", Path.home() / ".cache" / "clusterspace"))
    return root / f"rclpy-venv-{key[:12]}"


def rclpy_python() -> str:
    """The Python of the cached rclpy virtualenv, building it first if needed.

    Skips the calling test (with the pip output as the reason) only when the package index
    cannot be reached; any other build failure fails the test.
    """
    import fcntl
    import shutil

    import pytest

    venv = _rclpy_venv_dir()
    python = venv / "bin" / "python"
    if (venv / "ready").is_file():
        return str(python)
    venv.parent.mkdir(parents=True, exist_ok=True)
    with open(venv.parent / (venv.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another test run may be building it right now
        if (venv / "ready").is_file():
            return str(python)
        tmp = venv.with_name(venv.name + f".build-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "venv", str(tmp)], check=True)
        r = subprocess.run([str(tmp / "bin" / "python"), "-m", "pip", "install", "--quiet",
                            "--disable-pip-version-check", *RCLPY_REQUIREMENTS],
                           capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            shutil.rmtree(tmp, ignore_errors=True)
            out = r.stdout + r.stderr
            if any(e in out for e in _NETWORK_ERRORS):
                pytest.skip("the package index is unreachable, so the rclpy wheels cannot be "
                            f"installed: {out.strip().splitlines()[-1]}")
            raise RuntimeError(f"building the rclpy virtualenv failed:\n{out}")
        check = subprocess.run([str(tmp / "bin" / "python"), "-c", "import rclpy, nav_msgs, "
                                "sensor_msgs, geometry_msgs, std_msgs"],
                               capture_output=True, text=True, timeout=120)
        if check.returncode != 0:
            shutil.rmtree(tmp, ignore_errors=True)
            raise RuntimeError(f"the rclpy virtualenv does not import rclpy:\n{check.stderr}")
        # Built aside and renamed, so a half-built venv is never taken for a ready one. Only
        # bin/python (a symlink to the base interpreter) is used, which finds its
        # site-packages relative to itself: the rename is safe.
        if venv.exists():
            shutil.rmtree(venv)
        tmp.rename(venv)
        (venv / "ready").write_text("\n".join(RCLPY_REQUIREMENTS) + "\n")
    return str(python)


def ros_default_env() -> dict[str, str]:
    """ROS's default environment: no ROS_*, RMW_* or DDS variables (rclpy's defaults)."""
    drop = ("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_", "CYCLONEDDS_")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)
           and k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHONUNBUFFERED"] = "1"
    return env


class RosHost:
    """One host for a real-ROS test: a private network namespace holding only ``lo``.

    Inside it every process runs on DDS domain 0 with ROS's default environment (nothing
    set) on the rclpy side and clusterspace's defaults on ours, and no other test run on
    this machine can interfere. Where network namespaces are unavailable (not root) the
    machine's loopback is used with a domain id of the test's own (``ROS_DOMAIN_ID``).
    Every process started is stopped by its pid (:meth:`close`).
    """

    def __init__(self) -> None:
        self.procs = Procs()
        self._holder: subprocess.Popen | None = None
        self.domain = 0
        try:
            holder = subprocess.Popen(["unshare", "-n", "sleep", "3600"],
                                      start_new_session=True)
            ok = wait_for(lambda: self._netns_of(holder.pid) != self._netns_of(os.getpid()),
                          5.0)
            up = ok and subprocess.run(["nsenter", "-t", str(holder.pid), "-n", "ip", "link",
                                        "set", "lo", "up"], capture_output=True).returncode == 0
            if up:
                self._holder = holder
            else:
                holder.kill()
                holder.wait(5)
        except (OSError, FileNotFoundError):
            pass
        if self._holder is None:
            self.domain = fresh_domain()

    @staticmethod
    def _netns_of(pid: int) -> str:
        try:
            return os.readlink(f"/proc/{pid}/ns/net")
        except OSError:
            return ""

    @property
    def isolated(self) -> bool:
        """True inside a private network namespace (ROS's default domain 0)."""
        return self._holder is not None

    def _prefix(self) -> list[str]:
        if self._holder is None:
            return []
        return ["nsenter", "-t", str(self._holder.pid), "-n", "--"]

    def rclpy_env(self) -> dict[str, str]:
        env = ros_default_env()
        if not self.isolated:
            env["ROS_DOMAIN_ID"] = str(self.domain)
        return env

    def start_rclpy(self, script: str, args: list[str], log: Path) -> subprocess.Popen:
        """Start ``tests/ros2_scripts/<script>`` with the rclpy virtualenv's Python."""
        return self.procs.start_cmd(self._prefix() + [rclpy_python(), str(SCRIPTS / script),
                                                      *args], log, self.rclpy_env())

    def start_clusterspace(self, args: list[str], log: Path, **kw) -> subprocess.Popen:
        """Start ``python -m clusterspace ARGS`` (our defaults: loopback configuration)."""
        env = loopback_env()
        if not self.isolated:
            args = [*args, "--domain-id", str(self.domain)]
        return self.procs.start_cmd(self._prefix() + [sys.executable, "-m", "clusterspace",
                                                      *args], log, env, **kw)

    def start_robot_node(self, args: list[str], log: Path) -> subprocess.Popen:
        """Start one simulated robot, ``python -m clusterspace.io.ros2.robot_node ARGS``."""
        if not self.isolated:
            args = [*args, "--domain-id", str(self.domain)]
        return self.procs.start_cmd(self._prefix() + [sys.executable, "-m",
                                                      "clusterspace.io.ros2.robot_node", *args],
                                    log, loopback_env())

    def start_script(self, script: str, args: list[str], log: Path) -> subprocess.Popen:
        """Start ``tests/ros2_scripts/<script>`` with clusterspace's Python and defaults."""
        env = loopback_env()
        if not self.isolated:
            env["ROS_DOMAIN_ID"] = str(self.domain)
        return self.procs.start_cmd(self._prefix() + [sys.executable, str(SCRIPTS / script),
                                                      *args], log, env)

    def close(self) -> None:
        self.procs.close()
        if self._holder is not None:
            self._holder.kill()
            self._holder.wait(5)


def read_jsonl(path: Path) -> list[dict]:
    """The complete lines of a JSON-lines log another process is writing (none if missing)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:  # a line being written right now
            pass
    return out


def robot_commands(path: Path) -> list[tuple[float, float, float, float]]:
    """``(wall, vx, vy, wz)`` of every command a simulated robot's log recorded."""
    return [(d["wall"], d["vx"], d["vy"], d["wz"]) for d in read_jsonl(path) if "vx" in d]
