"""The fleet/control command lines refuse bad input clearly and leave nothing half-written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ros2_support import fresh_domain, loopback_env

SCENARIO = Path(__file__).parent / "data" / "ros2-triangle.toml"


def _run(args: list[str], timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clusterspace", *args], env=loopback_env(),
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def test_control_without_robots_fails_naming_them_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    r = _run(["control", str(SCENARIO), "--transport", "ros2", "--domain-id",
              str(fresh_domain()), "--wait", "1.5", "--out", str(out), "--no-stdin"])
    assert r.returncode == 2, r.stderr
    assert "no state within 1.5 s" in r.stderr
    assert "/robot1, /robot2, /robot3" in r.stderr
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no partial results folder left behind


def test_fleet_rejects_wrong_namespaces():
    r = _run(["fleet", str(SCENARIO), "--namespaces", "/a,/b"])
    assert r.returncode == 2
    assert "namespaces: the scenario has 3 robots, got 2" in r.stderr
    r = _run(["fleet", str(SCENARIO), "--namespaces", "/a,/b,/1c"])
    assert r.returncode == 2
    assert "namespace '/1c'" in r.stderr
