"""Shared helpers for the ROS 2 / DDS tests: loopback environment, processes, teardown."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import clusterspace
from clusterspace.io.ros2.config import dds_environment, loopback_config_path

SRC = Path(clusterspace.__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / "ros2_scripts"
_domains = itertools.count()


def fresh_domain() -> int:
    """A DDS domain id unlikely to be used by another test run on this machine."""
    return 100 + (os.getpid() * 7 + next(_domains)) % 120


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
        fh = open(log, "w")
        p = subprocess.Popen([sys.executable, *args], env=loopback_env(), stdout=fh,
                             stderr=subprocess.STDOUT, start_new_session=True, **kw)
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
