"""A simulated fleet (one process per robot) and the controller (another process) over DDS.

Both tests start real processes that talk DDS over loopback (the bundled loopback-only Cyclone
DDS configuration), on a domain id of their own.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.base import wrap_angle
from ros2_support import Procs, fresh_domain, read_jsonl, robot_commands, wait_for

SCENARIO = Path(__file__).parent / "data" / "ros2-triangle.toml"
TIMEOUT = 0.5


@pytest.fixture
def procs():
    p = Procs()
    yield p
    p.close()


def _true_mse(out: Path, logs: Path, window_start: float) -> dict[str, float]:
    """Mean squares of the *true* cluster errors, from the robots' own pose logs."""
    metrics = json.loads((out / "metrics.json").read_text())
    t0 = metrics["ros2"]["t0_wall"]
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    cl = cs.cluster("triangle3")
    t = np.array([float(r["t"]) for r in rows])
    C_des = np.array([[float(r[f"des_{c}"]) for c in cl.cluster_vars] for r in rows])
    R = np.zeros((len(t), 3 * cl.n))
    for i in range(cl.n):
        poses = [d for d in read_jsonl(logs / f"robot{i + 1}.jsonl") if "pose" in d]
        tw = np.array([d["wall"] for d in poses]) - t0
        P = np.array([d["pose"] for d in poses])
        R[:, 3 * i] = np.interp(t, tw, P[:, 0])
        R[:, 3 * i + 1] = np.interp(t, tw, P[:, 1])
        R[:, 3 * i + 2] = wrap_angle(np.interp(t, tw, np.unwrap(P[:, 2])))
    e = cl.forward(R) - C_des
    e[:, cl.angle_mask] = wrap_angle(e[:, cl.angle_mask])
    win = t >= window_start
    return {c: float(np.mean(e[win, j] ** 2)) for j, c in enumerate(cl.cluster_vars)}


def test_fleet_and_controller_over_dds_track_like_the_simulation(tmp_path, procs):
    from clusterspace.sim import load_scenario, simulate

    domain = fresh_domain()
    logs, out = tmp_path / "logs", tmp_path / "out"
    fleet = procs.start(["-m", "clusterspace", "fleet", str(SCENARIO), "--duration", "150",
                         "--domain-id", str(domain), "--log-dir", str(logs)],
                        tmp_path / "fleet.log")
    # The machine may be loaded (2 shared cores): a longer timeout and auto-resume keep a
    # scheduling hiccup from stopping this tracking test; the watchdog has its own test below.
    ctrl = procs.start(["-m", "clusterspace", "control", str(SCENARIO), "--transport", "ros2",
                        "--wait", "90",
                        "--domain-id", str(domain), "--out", str(out), "--no-stdin",
                        "--timeout", "1.0", "--auto-resume"], tmp_path / "control.log")
    rc = ctrl.wait(210)
    log = (tmp_path / "control.log").read_text()
    assert rc == 0, log
    assert fleet.poll() is None, (tmp_path / "fleet.log").read_text()  # robots still up
    procs.stop(fleet)
    # The same results folder as `clusterspace run`, plus the transport's events.
    for name in ("metrics.json", "timeseries.csv", "log.mcap", "scenario.json", "events.jsonl"):
        assert (out / name).is_file(), name
    fleet_m = json.loads((out / "metrics.json").read_text())
    assert fleet_m["ros2"]["accepted_messages"] > 1000  # 3 robots x (fix + imu) x 10 Hz x 20 s
    sc = load_scenario(SCENARIO)
    _, sim_m, _ = simulate(sc)
    # Sensed-state errors (what the controller saw), per controlled variable.
    for name in sc.controlled:
        a = fleet_m["variables"][name]["mse_estimated"]
        b = sim_m["variables"][name]["mse_estimated"]
        tol = 0.0005 if name in ("thc", "beta") else 0.003
        assert abs(a - b) <= 0.5 * b + tol, (name, a, b)
    # True errors (from the robots' ground-truth logs) against the simulator's true errors.
    true = _true_mse(out, logs, sc.scoring.start)
    for name in sc.controlled:
        a, b = np.sqrt(true[name]), np.sqrt(sim_m["variables"][name]["mse_true"])
        tol = 0.01 if name in ("thc", "beta") else 0.05
        assert a <= 2.0 * b + tol, (name, a, b)
    # Converged to the commanded triangle (p = q = 6 m, beta = 90 deg), sensed at the end.
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    last = rows[-20:]
    for var, want, tol in (("p", 6.0, 0.4), ("q", 6.0, 0.4), ("beta", np.pi / 2, 0.1)):
        got = np.mean([float(r[f"est_{var}"]) for r in last])
        assert abs(got - want) < tol, (var, got)


def test_controller_on_odometry_poses_tracks_like_the_simulation(tmp_path, procs):
    """State from nav_msgs/Odometry (the usual ROS 2 robot): the fleet's odom carries the
    simulator's true pose, so the sensed errors are the true ones."""
    from clusterspace.sim import load_scenario, simulate

    domain = fresh_domain()
    out = tmp_path / "out"
    procs.start(["-m", "clusterspace", "fleet", str(SCENARIO), "--duration", "150",
                 "--domain-id", str(domain)], tmp_path / "fleet.log")
    ctrl = procs.start(["-m", "clusterspace", "control", str(SCENARIO), "--transport", "ros2",
                        "--wait", "90",
                        "--domain-id", str(domain), "--out", str(out), "--no-stdin",
                        "--state", "odom", "--timeout", "1.0", "--auto-resume"],
                       tmp_path / "control.log")
    assert ctrl.wait(210) == 0, (tmp_path / "control.log").read_text()
    m = json.loads((out / "metrics.json").read_text())
    # odometry carried the state: 3 robots x 20 Hz x 20 s is 1200 messages; a fleet starved
    # of CPU on a loaded machine publishes fewer (759 seen), so ask for a quarter of them
    assert m["ros2"]["accepted_messages"] > 300
    _, sim_m, _ = simulate(load_scenario(SCENARIO))
    for name, v in m["variables"].items():
        a, b = np.sqrt(v["mse_estimated"]), np.sqrt(sim_m["variables"][name]["mse_true"])
        tol = 0.01 if name in ("thc", "beta") else 0.05
        assert a <= 2.0 * b + tol, (name, a, b)


def _pids(fleet_log: Path) -> list[int] | None:
    m = re.search(r"\(pids ([\d, ]+)\)", fleet_log.read_text())
    return [int(p) for p in m.group(1).split(",")] if m else None


def test_killing_a_robot_stops_every_robot_reports_it_and_resumes_on_operator(tmp_path, procs):
    import subprocess

    domain = fresh_domain()
    logs, out = tmp_path / "logs", tmp_path / "out"
    clog, flog = tmp_path / "control.log", tmp_path / "fleet.log"
    fleet = procs.start(["-m", "clusterspace", "fleet", str(SCENARIO), "--duration", "150",
                         "--domain-id", str(domain), "--log-dir", str(logs)], flog)
    ctrl = procs.start(["-m", "clusterspace", "control", str(SCENARIO), "--transport", "ros2",
                        "--wait", "90",
                        "--domain-id", str(domain), "--out", str(out), "--duration", "60"],
                       clog, stdin=subprocess.PIPE)
    assert wait_for(lambda: "all robots present" in clog.read_text(), 100), clog.read_text()
    pids = _pids(flog)
    assert pids and len(pids) == 3
    # moving along the trajectory
    assert wait_for(lambda: any(abs(c[1]) > 0.05
                                for c in robot_commands(logs / "robot1.jsonl")), 30, interval=0.2)
    t_kill = time.time()
    os.kill(pids[1], signal.SIGKILL)  # robot 2 dies without a word

    assert wait_for(lambda: "watchdog tripped" in clog.read_text(), 5), clog.read_text()
    assert "/robot2 silent" in clog.read_text()
    assert wait_for(lambda: all(any(c[0] > t_kill and c[1:] == (0.0, 0.0, 0.0)
                                    for c in robot_commands(logs / f"{r}.jsonl"))
                                for r in ("robot1", "robot3")), 15, interval=0.2)
    for r in ("robot1", "robot3"):
        cmds = [c for c in robot_commands(logs / f"{r}.jsonl") if c[0] > t_kill]
        zero = [c for c in cmds if c[1:] == (0.0, 0.0, 0.0)]
        assert zero, (r, cmds[:5])
        # Zero within the timeout of the robot's last state (which came before the kill),
        # plus the watchdog's 20 ms poll and scheduling slack on a loaded machine.
        assert zero[0][0] - t_kill <= TIMEOUT + 0.5, (r, zero[0][0] - t_kill)
        print(f"{r}: first zero command {zero[0][0] - t_kill:.3f} s after the kill")
        # ...and nothing but zeros after that, in the order the robot received them (two
        # commands drained in one pass of its loop share a wall time, the older one first).
        first = next(k for k, c in enumerate(cmds) if c[1:] == (0.0, 0.0, 0.0))
        assert all(c[1:] == (0.0, 0.0, 0.0) for c in cmds[first:]), (r, cmds[first:][:5])

    # Robot 2 comes back (a new driver process): still stopped until the operator allows.
    t_back = time.time()
    procs.start(["-m", "clusterspace.io.ros2.robot_node", str(SCENARIO), "--index", "1",
                 "--namespace", "/robot2", "--domain-id", str(domain), "--duration", "120", "--log",
                 str(logs / "robot2-restarted.jsonl")], tmp_path / "robot2b.log")
    assert wait_for(lambda: "/robot2 reporting again" in clog.read_text(), 40), clog.read_text()
    def held() -> list:
        return [c for c in robot_commands(logs / "robot1.jsonl") if c[0] > t_back]

    assert wait_for(lambda: len(held()) >= 5, 15, interval=0.2)  # half a second of commands or more
    assert all(c[1:] == (0.0, 0.0, 0.0) for c in held())

    def resume() -> bool:
        # Refused while any robot is silent (a loaded machine can starve one briefly): retry.
        ctrl.stdin.write(b"resume\n")
        ctrl.stdin.flush()
        time.sleep(0.3)
        return "resumed by the operator" in clog.read_text()

    assert wait_for(resume, 15, interval=0.2), clog.read_text()
    t_resume = time.time()

    def moving_again() -> bool:
        return any(abs(c[1]) > 0.01 or abs(c[3]) > 0.01 for c in robot_commands(
            logs / "robot1.jsonl") if c[0] > t_resume + 0.2)

    assert wait_for(moving_again, 20, interval=0.2), robot_commands(logs / "robot1.jsonl")[-5:]

    ctrl.send_signal(signal.SIGTERM)  # the operator ends the run: results are written
    assert ctrl.wait(60) == 0, clog.read_text()
    assert fleet.poll() is None  # nothing crashed: the fleet and its other robots run on
    assert "robot /robot2 exited" in flog.read_text()
    events = read_jsonl(out / "events.jsonl")
    silent = [e for e in events if e.get("event") == "silent"]
    assert any(e["robots"] == ["/robot2"] for e in silent), silent
    assert any(e.get("event") == "resumed" for e in events)
    metrics = json.loads((out / "metrics.json").read_text())
    assert "/robot2" in metrics["ros2"]["silent_robots"]
    assert metrics["held_ticks"] >= 10
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    assert any("watchdog" in (r.get("reason") or "") or r["held"] == "1.0" for r in rows)
