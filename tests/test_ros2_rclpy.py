"""clusterspace against real ROS 2: stock rclpy nodes (rmw_fastrtps_cpp, Fast DDS) over loopback.

The rclpy side runs in a virtualenv built from the package index's ROS wheels
(``ros2_support.rclpy_python``, cached) with ROS's default environment: nothing set, domain
0, inside a private network namespace holding only ``lo`` (``ros2_support.RosHost``), so
the one-host defaults of both sides are what is tested. Every process is stopped by its pid.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from ros2_support import RosHost, read_jsonl, robot_commands, wait_for

SCENARIO = Path(__file__).parent / "data" / "ros2-triangle.toml"
POSES = ((5.5, 1.0, 90.0), (1.0, 4.5, 90.0), (0.0, -2.5, 90.0))  # the scenario's initial poses


@pytest.fixture
def host():
    h = RosHost()
    yield h
    h.close()


def _start_unicycles(host: RosHost, logs: Path, tmp: Path, stamped: bool = False) -> list:
    logs.mkdir(exist_ok=True)
    procs = []
    for i, (x, y, yaw) in enumerate(POSES):
        args = [f"/robot{i + 1}", str(x), str(y), str(yaw), str(logs / f"robot{i + 1}.jsonl")]
        procs.append(host.start_rclpy("rclpy_unicycle.py", args + (["--stamped"] * stamped),
                                      tmp / f"unicycle{i + 1}.log"))
    return procs


def _cluster_from_logs(logs: Path) -> np.ndarray:
    """The true cluster state now, from the rclpy robots' own latest poses."""
    R = []
    for i in range(3):
        poses = [d["pose"] for d in read_jsonl(logs / f"robot{i + 1}.jsonl") if "pose" in d]
        R.extend(poses[-1])
    return cs.cluster("triangle3").forward(np.array(R))


def test_rclpy_teleop_drives_the_fleet_and_reads_odometry_with_both_qos(tmp_path, host):
    host.start_clusterspace(["fleet", str(SCENARIO), "--duration", "120", "--log-dir",
                             str(tmp_path / "logs")], tmp_path / "fleet.log")
    teleop = host.start_rclpy("rclpy_teleop.py", ["0.3", "3"], tmp_path / "teleop.log")
    assert teleop.wait(120) == 0, (tmp_path / "teleop.log").read_text()
    lines = [ln for ln in (tmp_path / "teleop.log").read_text().splitlines()
             if ln.startswith("{")]
    assert lines, (tmp_path / "teleop.log").read_text()
    r = json.loads(lines[-1])
    # Odometry (fixed-size covariance arrays: the XTypes case) reached rclpy with both profiles.
    assert r["counts"]["default"] > 30 and r["counts"]["sensor_data"] > 30, r
    assert r["frame_id"] == "map" and r["child_frame_id"] == "robot1/base_link", r
    # Sensible covariances: small on x, y, yaw; 1e6 on what a ground robot does not estimate.
    diag = r["pose_cov_diag"]
    assert 0 < diag[0] < 0.01 and 0 < diag[1] < 0.01 and 0 < diag[5] < 0.01, diag
    assert diag[2] == diag[3] == diag[4] == 1e6, diag
    # 0.3 m/s for 3 s north (yaw 90 deg): 0.9 m less the robot's acceleration and lag, and
    # less any stop by the robot's 0.5 s command timeout should a loaded machine delay the
    # teleop; never more.
    dx, dy = (r["last"][0] - r["first"][0]), (r["last"][1] - r["first"][1])
    assert abs(dx) < 0.05 and 0.3 < dy < 1.0, r
    # The Twist got through: the simulated robot logged the teleop's commands.
    cmds = robot_commands(tmp_path / "logs" / "robot1.jsonl")
    assert any(abs(c[1] - 0.3) < 1e-9 for c in cmds), cmds[:5]
    # The fleet's robots are ROS nodes in the graph, each in its namespace.
    for i in (1, 2, 3):
        assert f"/robot{i}/simulated_robot" in r["nodes"], r["nodes"]


def test_control_drives_three_rclpy_unicycles_to_the_triangle_and_stops_them_on_a_kill(
        tmp_path, host):
    logs = tmp_path / "logs"
    robots = _start_unicycles(host, logs, tmp_path)
    clog = tmp_path / "control.log"
    ctrl = host.start_clusterspace(
        ["control", str(SCENARIO), "--transport", "ros2",
         "--wait", "90", "--out", str(tmp_path / "out"),
         "--no-stdin", "--duration", "120", "--timeout", "0.35", "--auto-resume"], clog)
    assert wait_for(lambda: "all robots present" in clog.read_text(), 100), clog.read_text()
    t_start = time.time()

    # Converges to the scenario's triangle, p = q = 6 m, beta = 90 deg (true poses).
    cl = cs.cluster("triangle3")
    ip, iq, ib = (cl.cluster_vars.index(v) for v in ("p", "q", "beta"))

    def converged() -> bool:
        C = _cluster_from_logs(logs)
        return abs(C[ip] - 6) < 0.3 and abs(C[iq] - 6) < 0.3 and abs(C[ib] - math.pi / 2) < 0.08

    assert wait_for(converged, 40, interval=0.2), (_cluster_from_logs(logs), clog.read_text())
    print(f"converged {time.time() - t_start:.1f} s after the start")
    time.sleep(1.0)
    C = _cluster_from_logs(logs)
    assert abs(C[ip] - 6) < 0.3 and abs(C[iq] - 6) < 0.3, C  # and stays there
    assert any(abs(c[1]) > 0.05 for c in robot_commands(logs / "robot1.jsonl"))

    t_kill = time.time()
    robots[1].send_signal(signal.SIGKILL)  # robot 2 dies without a word
    robots[1].wait(10)
    assert wait_for(lambda: "watchdog tripped" in clog.read_text(), 10), clog.read_text()
    time.sleep(1.0)
    for r in ("robot1", "robot3"):
        cmds = [c for c in robot_commands(logs / f"{r}.jsonl") if c[0] > t_kill]
        zero = [c for c in cmds if c[1:] == (0.0, 0.0, 0.0)]
        assert zero, (r, cmds[:5])
        print(f"{r}: first zero command {zero[0][0] - t_kill:.3f} s after the kill")
        assert zero[0][0] - t_kill <= 0.5, (r, zero[0][0] - t_kill)
        assert all(c[1:] == (0.0, 0.0, 0.0) for c in cmds if c[0] >= zero[0][0]), r
    ctrl.send_signal(signal.SIGTERM)
    assert ctrl.wait(60) == 0, clog.read_text()
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert "/robot2" in metrics["ros2"]["silent_robots"]
    assert metrics["ros2"]["accepted_messages"] > 300  # fix + imu from Fast DDS, both 10 Hz
    assert metrics["ros2"]["rejected_messages"] == 0, (tmp_path / "out" / "events.jsonl")


def test_rclpy_node_commands_the_cluster_by_goal_and_estop_and_reads_state_and_tf(
        tmp_path, host):
    logs = tmp_path / "logs"
    host.start_clusterspace(["fleet", str(SCENARIO), "--duration", "200", "--log-dir",
                             str(logs)], tmp_path / "fleet.log")
    clog = tmp_path / "control.log"
    out = tmp_path / "out"
    ctrl = host.start_clusterspace(
        ["control", str(SCENARIO), "--transport", "ros2",
         "--wait", "90", "--out", str(out), "--no-stdin",
         "--duration", "180", "--timeout", "1.0", "--auto-resume"], clog)
    assert wait_for(lambda: "all robots present" in clog.read_text(), 100), clog.read_text()
    tf = host.start_script("read_tf.py", ["6"], tmp_path / "tf.log")
    client = host.start_rclpy("rclpy_cluster_client.py", [], tmp_path / "client.log")
    assert client.wait(170) == 0, (tmp_path / "client.log").read_text() + clog.read_text()
    steps = {d["step"]: d for d in read_jsonl(tmp_path / "client.log")}

    # In the ROS graph as /clusterspace, with its topics and ROS type names.
    g = steps["graph"]
    assert "/clusterspace" in g["nodes"]
    assert g["publishes"]["/tf"] == ["tf2_msgs/msg/TFMessage"]
    assert g["publishes"]["/cluster/estimated_pose"] == ["geometry_msgs/msg/PoseStamped"]
    assert g["publishes"]["/cluster/estimated_state"] == ["sensor_msgs/msg/JointState"]
    assert g["publishes"]["/robot1/cmd_vel"] == ["geometry_msgs/msg/Twist"]
    assert g["subscribes"]["/goal_pose"] == ["geometry_msgs/msg/PoseStamped"]
    assert g["subscribes"]["/cluster/estop"] == ["std_msgs/msg/Bool"]
    assert g["subscribes"]["/robot1/fix"] == ["sensor_msgs/msg/NavSatFix"]
    assert g["subscribes"]["/robot1/imu"] == ["sensor_msgs/msg/Imu"]
    # The cluster state, named.
    s = steps["state"]
    assert s["frame_id"] == "map"
    assert s["names"] == list(cs.cluster("triangle3").cluster_vars) == s["desired_names"]
    # The goal moved the cluster there (checked by the client on the estimated pose).
    assert steps["goal_reached"]["ok"], steps
    # E-stop: zero commands from then on; resume alone moves nothing; a fresh goal does.
    t_estop, t_resume, t_goal2 = (steps[k]["wall"] for k in ("estop", "resume", "goal2_sent"))
    for r in ("robot1", "robot2", "robot3"):
        cmds = robot_commands(logs / f"{r}.jsonl")
        stopped = [c for c in cmds if t_estop + 0.3 < c[0] < t_goal2]
        assert stopped and all(c[1:] == (0.0, 0.0, 0.0) for c in stopped), (r, stopped[:5])
        assert any(c[0] > t_resume + 0.5 for c in stopped)  # held after the resume, too
    assert steps["moving_again"]["ok"], steps
    # /tf: the cluster frame, the desired one and every robot's, all children of map.
    assert tf.wait(60) == 0, (tmp_path / "tf.log").read_text()
    frames = json.loads((tmp_path / "tf.log").read_text().splitlines()[-1])["frames"]
    for child in ("cluster", "cluster_desired", "robot1/base_link_estimate",
                  "robot2/base_link_estimate", "robot3/base_link_estimate"):
        assert frames.get(child, [None])[0] == "map", frames

    ctrl.send_signal(signal.SIGTERM)
    assert ctrl.wait(60) == 0, clog.read_text()
    events = [e for e in read_jsonl(out / "events.jsonl") if e.get("kind") == "operator"]
    kinds = [e["event"] for e in events]
    assert kinds.count("goal") >= 2 and "estop" in kinds and "resume" in kinds, events
    refused = [e["message"] for e in events if e["event"] == "refused"]
    assert any("header.frame_id 'odom': expected 'map'" in m for m in refused), refused
    # The results mark every tick from the e-stop to the fresh goal as held.
    t0 = json.loads((out / "metrics.json").read_text())["ros2"]["t0_wall"]
    rows = list(csv.DictReader((out / "timeseries.csv").open()))
    window = [r for r in rows if t_estop + 0.3 < t0 + float(r["t"]) < t_goal2]
    assert len(window) > 20 and all(r["held"] == "1.0" for r in window), window[:3]


def test_twist_stamped_rclpy_robots_are_driven_on_odometry(tmp_path, host):
    logs = tmp_path / "logs"
    _start_unicycles(host, logs, tmp_path, stamped=True)
    clog = tmp_path / "control.log"
    out = tmp_path / "out"
    ctrl = host.start_clusterspace(
        ["control", str(SCENARIO), "--transport", "ros2",
         "--wait", "90", "--out", str(out), "--no-stdin",
         "--duration", "6", "--state", "odom", "--cmd-type", "twist_stamped",
         "--timeout", "1.0", "--auto-resume"], clog)
    assert ctrl.wait(180) == 0, clog.read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    # nav_msgs/Odometry from Fast DDS reached clusterspace, none rejected (frames match).
    assert metrics["ros2"]["accepted_messages"] > 120, metrics["ros2"]  # 3 x 10 Hz x 6 s
    assert metrics["ros2"]["rejected_messages"] == 0, (out / "events.jsonl").read_text()
    for i in (1, 2, 3):
        cmds = [d for d in read_jsonl(logs / f"robot{i}.jsonl") if "vx" in d]
        moving = [d for d in cmds if abs(d["vx"]) > 0.05 or abs(d["wz"]) > 0.05]
        assert moving, (i, cmds[:5])
        # TwistStamped: stamped at publication (ROS time) in the robot's body frame.
        assert all(d["frame_id"] == f"robot{i}/base_link" for d in cmds)
        assert all(abs(d["wall"] - d["stamp"]) < 1.0 for d in cmds), cmds[:3]
        poses = [d["pose"] for d in read_jsonl(logs / f"robot{i}.jsonl") if "pose" in d]
        assert math.dist(poses[0][:2], poses[-1][:2]) > 0.3, (i, poses[0], poses[-1])
