"""4-DOF and 6-DOF robots over ROS 2: 3-D Twist and Odometry, bounds, 3-D fleets, rclpy.

The conversions and bounds are checked without DDS; the rest runs real processes over
loopback (the bundled loopback-only Cyclone DDS configuration) on domain ids of their own,
and a stock rclpy node (Fast DDS, ROS's defaults) in a private network namespace.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import clusterspace as cs
from clusterspace.base import wrap_angle
from clusterspace.io.ros2.msgs import (
    Quaternion,
    euler_from_quaternion,
    quaternion_from_euler,
    quaternion_from_yaw,
    rotation_from_quaternion,
)
from clusterspace.io.ros2.transport import VelocityBounds
from clusterspace.models.robots3d import rotation_matrix
from ros2_support import SCRIPTS, Procs, RosHost, fresh_domain, loopback_env, read_jsonl, wait_for

HALF_PI = 0.5 * math.pi


@pytest.fixture
def procs():
    p = Procs()
    yield p
    p.close()


# ----------------------------------------------------------------------------- conversions
def _angles(rng: np.random.Generator, m: int) -> np.ndarray:
    """Random (roll, pitch, yaw), plus pitch at and within 1e-9..1e-4 rad of +-90 deg."""
    a = np.column_stack([rng.uniform(-math.pi, math.pi, m), rng.uniform(-HALF_PI, HALF_PI, m),
                         rng.uniform(-math.pi, math.pi, m)])
    near = []
    for sign in (1.0, -1.0):
        for eps in (0.0, 1e-9, 1e-6, 1e-4):
            for r, y in ((0.3, -1.2), (-2.0, 2.5), (0.0, 0.0)):
                near.append((r, sign * (HALF_PI - eps), y))
    return np.vstack([a, near])


def test_quaternion_from_euler_matches_an_independent_z_y_x_formula():
    """Against scipy's intrinsic Z-Y'-X'' Euler rotation and robots3d.rotation_matrix,
    including pitch at and near +-90 deg."""
    for roll, pitch, yaw in _angles(np.random.default_rng(5), 400):
        q = quaternion_from_euler(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
        ref = -ref if ref[3] < 0 else ref
        assert np.allclose([q.x, q.y, q.z, q.w], ref, atol=1e-12), (roll, pitch, yaw)
        assert q.w >= 0.0
        assert np.allclose(rotation_from_quaternion(q), rotation_matrix(roll, pitch, yaw),
                           atol=1e-12)
    for yaw in np.linspace(-math.pi, math.pi, 13):
        a, b = quaternion_from_euler(0.0, 0.0, yaw), quaternion_from_yaw(yaw)
        va, vb = np.array([a.x, a.y, a.z, a.w]), np.array([b.x, b.y, b.z, b.w])
        assert np.allclose(va, vb) or np.allclose(va, -vb)  # q and -q: the same rotation


def test_euler_from_quaternion_inverts_it_and_stays_valid_at_the_gimbal_lock():
    for roll, pitch, yaw in _angles(np.random.default_rng(6), 400):
        q = quaternion_from_euler(roll, pitch, yaw)
        r, p, y = euler_from_quaternion(q)
        assert all(math.isfinite(v) for v in (r, p, y))
        assert -HALF_PI <= p <= HALF_PI
        # Always a valid decomposition of the same rotation (scipy's matrix as the reference).
        R_ref = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        assert np.allclose(rotation_matrix(r, p, y), R_ref, atol=1e-9), (roll, pitch, yaw)
        if abs(abs(pitch) - HALF_PI) > 1e-4:
            assert abs(p - pitch) < 1e-9
            assert abs(wrap_angle(r - roll)) < 1e-7 and abs(wrap_angle(y - yaw)) < 1e-7
        else:
            # At the lock only roll - yaw (pitch +90 deg) or roll + yaw (-90 deg) is defined.
            s = -1.0 if pitch > 0 else 1.0
            assert abs(p - pitch) < 1e-4
            assert abs(wrap_angle((r + s * y) - (roll + s * yaw))) < 1e-4
    # A scaled quaternion is normalised; garbage is refused, naming the field.
    q = quaternion_from_euler(0.1, 0.2, 0.3)
    r, p, y = euler_from_quaternion(Quaternion(2 * q.x, 2 * q.y, 2 * q.z, 2 * q.w))
    assert np.allclose((r, p, y), (0.1, 0.2, 0.3))
    for bad in (Quaternion(0.0, 0.0, 0.0, 0.0), Quaternion(math.nan, 0.0, 0.0, 1.0)):
        with pytest.raises(ValueError, match="orientation: expected a finite non-zero"):
            euler_from_quaternion(bad)


# ----------------------------------------------------------------------------- bounds
def test_velocity_bounds_for_4dof_and_6dof_twists():
    four = VelocityBounds(linear=3.0, angular=1.0, climb=2.0, descent=1.0, dof="4dof")
    # horizontal norm scaled, vertical clipped to climb/descent, roll/pitch rates dropped
    lin, ang, changed = four.clamp_twist((3.0, 4.0, 5.0), (0.4, -0.4, -3.0))
    assert changed and lin == pytest.approx((1.8, 2.4, 2.0)) and ang == (0.0, 0.0, -1.0)
    assert four.clamp_twist((0.0, 0.0, -4.0), (0.0, 0.0, 0.5))[0] == (0.0, 0.0, -1.0)
    assert four.clamp_twist((1.0, 0.5, 0.5), (0.0, 0.0, 0.5)) == (
        (1.0, 0.5, 0.5), (0.0, 0.0, 0.5), False)
    six = VelocityBounds(linear=1.0, angular=0.5, dof="6dof")
    lin, ang, changed = six.clamp_twist((0.0, 3.0, 4.0), (0.3, 0.4, 0.0))
    assert changed and lin == pytest.approx((0.0, 0.6, 0.8)) and ang == (0.3, 0.4, 0.0)
    lin, ang, _ = six.clamp_twist((0.1, 0.0, 0.0), (0.0, 3.0, 4.0))
    assert ang == pytest.approx((0.0, 0.3, 0.4)) and lin == (0.1, 0.0, 0.0)
    for b in (four, six):
        assert b.clamp_twist((0.1, 0.0, math.nan), (0.0, 0.0, 0.1)) == (
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
    # What a robot refuses, by field and bound.
    assert four.violation((0.0, 0.0, 2.5), (0.0, 0.0, 0.0)) == (
        "linear.z = 2.5 m/s: expected a climb of at most 2")
    assert "descent of at most 1" in four.violation((0.0, 0.0, -1.5), (0.0, 0.0, 0.0))
    assert "angular.z = -1.5 rad/s" in four.violation((0.0, 0.0, 0.0), (0.0, 0.0, -1.5))
    assert four.violation((0.0, 0.0, 0.0), (9.0, 9.0, 0.0)) is None  # ignored, not refused
    assert four.violation((0.0, 0.0, 0.0), (0.0, math.nan, 0.0)) == (
        "angular.y = nan: expected a finite number")
    assert six.violation((0.0, 0.6, 0.8), (0.0, 0.3, 0.4)) is None  # on the bound
    assert six.violation((0.0, 0.0, 1.5), (0.0, 0.0, 0.0)) == (
        "|linear| = 1.5 m/s: expected at most 1 m/s")
    assert "|angular| = 0.6 rad/s" in six.violation((0.0, 0.0, 0.0), (0.0, 0.6, 0.0))
    with pytest.raises(ValueError, match="velocity bound climb"):
        VelocityBounds(linear=1.0, angular=1.0, dof="4dof")
    with pytest.raises(ValueError, match="dof"):
        VelocityBounds(dof="3d")


def test_plant_configuration_of_the_bundled_3d_scenarios():
    from clusterspace.io.ros2.plant import Ros2PlantConfig
    from clusterspace.scenario import load_scenario

    drones = Ros2PlantConfig.from_scenario(load_scenario("drones-3"))
    assert (drones.dof, drones.state, drones.topics) == (4, "gps", ("fix", "imu"))
    assert drones.command_names == ("vx", "vy", "vz", "yaw_rate")
    b = drones.bounds
    assert (b.dof, b.linear, b.climb, b.descent) == ("4dof", 3.0, 2.0, 1.0)
    assert b.angular == pytest.approx(math.radians(60.0))
    blimps = Ros2PlantConfig.from_scenario(load_scenario("blimps-2"), state="odom")
    assert (blimps.dof, blimps.command_names) == (4, ("v", "vz", "yaw_rate"))
    craft = Ros2PlantConfig.from_scenario(load_scenario("spacecraft-3"))
    assert (craft.dof, craft.bounds.dof, craft.bounds.linear) == (6, "6dof", 1.0)
    assert craft.bounds.angular == pytest.approx(math.radians(30.0))
    assert craft.command_names == ("vx", "vy", "vz", "wx", "wy", "wz")
    with pytest.raises(ValueError, match="VelocityBounds"):
        Ros2PlantConfig(namespaces=("/a",), dof=6, command_names=craft.command_names)


def test_robot_nodes_of_the_bundled_3d_scenarios_map_twists_to_their_commands():
    """Each 3-D model takes its Twist fields (4-DOF: roll and pitch rates ignored; a blimp
    ignores linear.y) and refuses NaN or out-of-bounds twists, naming the field."""
    from clusterspace.io.ros2.geo import DEFAULT_ORIGIN
    from clusterspace.io.ros2.msgs import Twist, Vector3
    from clusterspace.io.ros2.robot_node import SimulatedRobotNode, parts_from_scenario

    tw = Twist(Vector3(0.3, 0.2, -0.4), Vector3(0.05, -0.06, 0.1))
    expect = {"drones-3": (4, [[0.3, 0.2, -0.4, 0.1]]),
              "blimps-2": (4, [[0.3, -0.4, 0.1]]),
              "spacecraft-3": (6, [[0.3, 0.2, -0.4, 0.05, -0.06, 0.1]])}
    for name, (dof, row) in expect.items():
        parts = parts_from_scenario(name, 1)
        assert parts.dof == dof and parts.pose0.shape == (dof,)
        node = SimulatedRobotNode(parts, None, DEFAULT_ORIGIN)
        cmd, reason = node.twist_to_command(tw)
        assert reason is None, (name, reason)
        np.testing.assert_allclose(cmd, row, err_msg=name)
        bad, reason = node.twist_to_command(Twist(Vector3(0.0, 0.0, math.inf), Vector3()))
        assert reason == "linear.z = inf: expected a finite number" and not bad.any()
        fast, reason = node.twist_to_command(Twist(Vector3(0.0, 0.0, 9.0), Vector3()))
        assert reason is not None and "9" in reason and not fast.any(), name


# ----------------------------------------------------------------------------- fleets
# What both fleets share: GPS and attitude sensing, the fused estimator, P control with one
# gain for every kind of variable.
FLEET_SENSING_AND_CONTROL = """
[sensors.gps]
rate_hz = 10.0
cep_m = 0.05

[sensors.attitude]
rate_hz = 20.0
sigma_roll_pitch_deg = 0.2
sigma_yaw_deg = 0.2

[estimator]
type = "fused"

[controller]
law = "P"
kp = { position = 0.8, orientation = 0.8, relative = 0.8, shape = 0.8 }
"""

DRONES = """
name = "ros2-drones"
cluster = "triangle3_4dof"
heading_convention = "enu"
duration = 60.0
servo_rate_hz = 10.0
seed = 4

[robots]
model = "multirotor"
velocity_time_constant = 0.3
max_speed = 2.0
max_climb_rate = 1.0
max_descent_rate = 1.0
max_turn_rate = 45.0
internal_step = 0.02

[initial.cluster]
xc = 0.0
yc = 0.0
zc = 5.0
yawc = 0.0
pitchc = 0.0
rollc = 0.0
p = 4.0
q = 4.0
beta = 60.0
""" + FLEET_SENSING_AND_CONTROL + """
[controller.limits]
robot_speed = 1.5
robot_turn_rate = 40.0

[desired]
type = "regulation"

[desired.values]
xc = 2.0
yc = 1.0
zc = 7.0
yawc = 30.0
pitchc = 10.0
rollc = -8.0
p = 5.0
q = 5.0
"""

SPACECRAFT = """
name = "ros2-spacecraft"
cluster = "line2_6dof"
heading_convention = "enu"
duration = 60.0
servo_rate_hz = 10.0
seed = 5

[robots]
model = "rigid_body"
velocity_time_constant = 0.3
max_speed = 1.0
max_turn_rate = 40.0
max_accel = 1.0
max_angular_accel = 90.0
internal_step = 0.02

[initial.cluster]
xc = 0.0
yc = 0.0
zc = 10.0
yawc = 0.0
pitchc = 0.0
d = 4.0
""" + FLEET_SENSING_AND_CONTROL + """
[controller.limits]
robot_speed = 0.9
robot_turn_rate = 35.0

[desired]
type = "regulation"

[desired.values]
xc = 1.0
yc = -0.5
zc = 11.0
yawc = 20.0
pitchc = 10.0
rel_roll1 = 15.0
rel_yaw2 = -10.0
d = 5.0
"""


def _true_cluster(cl, logs: Path) -> np.ndarray | None:
    """The cluster now, from every robot's latest logged true pose (None before all log)."""
    R = []
    for i in range(cl.n):
        poses = [d["pose"] for d in read_jsonl(logs / f"robot{i + 1}.jsonl") if "pose" in d]
        if not poses:
            return None
        R.extend(poses[-1])
    return cl.forward(np.array(R))


@pytest.mark.parametrize("text, state", [(DRONES, "gps"), (SPACECRAFT, "odom")],
                         ids=["4dof-multirotors-on-fix-and-imu", "6dof-rigid-bodies-on-odom"])
def test_3d_fleet_and_controller_over_dds_converge(tmp_path, procs, text, state):
    """``clusterspace fleet`` runs the 3-D robots, ``clusterspace control --transport ros2``
    flies them over DDS to the commanded 3-D cluster (observed in the robots' true poses)."""
    from clusterspace.scenario import load_scenario

    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)
    sc = load_scenario(scenario)
    cl = cs.cluster(sc.cluster)
    want = dict(zip(cl.cluster_vars, _desired(sc, cl), strict=True))
    domain = fresh_domain()
    logs, out = tmp_path / "logs", tmp_path / "out"
    clog = tmp_path / "control.log"
    fleet = procs.start(["-m", "clusterspace", "fleet", str(scenario), "--duration", "600",
                         "--domain-id", str(domain), "--log-dir", str(logs)],
                        tmp_path / "fleet.log")
    ctrl = procs.start(["-m", "clusterspace", "control", str(scenario), "--transport", "ros2",
                        "--state", state, "--wait", "120", "--domain-id", str(domain),
                        "--out", str(out), "--no-stdin", "--timeout", "1.0", "--auto-resume"],
                       clog)
    assert wait_for(lambda: "all robots present" in clog.read_text(), 180), \
        clog.read_text() + (tmp_path / "fleet.log").read_text()
    t_start = time.monotonic()

    def errors() -> dict[str, float] | None:
        C = _true_cluster(cl, logs)
        if C is None:
            return None
        e = C - np.array([want[v] for v in cl.cluster_vars])
        e[cl.angle_mask] = wrap_angle(e[cl.angle_mask])
        return dict(zip(cl.cluster_vars, np.abs(e), strict=True))

    def converged() -> bool:
        e = errors()
        return e is not None and all(
            e[v] < (math.radians(2.0) if cl.angle_mask[k] else 0.1)
            for k, v in enumerate(cl.cluster_vars))

    # generous: on a loaded machine with numba's cache cold the controller compiles its
    # kernels after the robots are present (the fleet outlives this by its --duration)
    assert wait_for(converged, 240, interval=0.25), (errors(), clog.read_text())
    print(f"converged {time.monotonic() - t_start:.1f} s after the start:",
          {k: round(float(v), 4) for k, v in errors().items()})
    ctrl.send_signal(signal.SIGTERM)  # the operator ends the run: results are written
    assert ctrl.wait(90) == 0, clog.read_text()
    assert fleet.poll() is None, (tmp_path / "fleet.log").read_text()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["transport"] == "ros2"
    assert metrics["ros2"]["rejected_messages"] == 0, (out / "events.jsonl").read_text()
    assert metrics["ros2"]["accepted_messages"] > 100
    assert (out / "paths3d.png").is_file()
    # The robots were flown in 3-D: climb commands on linear.z, and (6-DOF) body rates
    # about x and y; a 4-DOF robot got none of those (its bounds drop them).
    cmds = [d for i in range(cl.n) for d in read_jsonl(logs / f"robot{i + 1}.jsonl")
            if "vz" in d]
    assert any(abs(d["vz"]) > 0.05 for d in cmds)
    assert not any("rejected" in d for d in cmds)
    tilt = [abs(d["wx"]) + abs(d["wy"]) for d in cmds]
    if sc.robots.model == "rigid_body":
        assert max(tilt) > 0.02, max(tilt)
    else:
        assert max(tilt) == 0.0


def _desired(sc, cl) -> np.ndarray:
    from clusterspace.scenario.build import initial_poses, make_desired

    C0 = cl.forward(initial_poses(sc, cl))
    return np.asarray(make_desired(sc, cl, C0)(1000.0)[0], dtype=float)


# ----------------------------------------------------------------------------- robot node
def test_a_6dof_robot_node_flies_refuses_bad_twists_and_stops_on_command_timeout(
        tmp_path, monkeypatch):
    """A simulated spacecraft (6-DOF) driven by full 3-D twists: it climbs and rolls; a
    NaN twist and one beyond its limits are refused with the field and bound named (the
    robot stops); when commands stop it times out to zero velocity and stands still."""
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from clusterspace.io.ros2 import msgs
    from clusterspace.io.ros2.transport import ControllerEndpoints

    domain = fresh_domain()
    log = tmp_path / "robot.jsonl"
    procs = Procs()
    ep = ControllerEndpoints(["/craft"], domain, topics=("odom",))

    def entries() -> list[dict]:
        return read_jsonl(log)

    def drive(lin, ang, seconds: float) -> None:
        # straight to the cmd_vel writer, past the controller's clamp: what a careless
        # client could send
        t_end = time.time() + seconds
        while time.time() < t_end:
            ep._writers[0].write(msgs.Twist(msgs.Vector3(*lin), msgs.Vector3(*ang)))
            time.sleep(0.05)

    try:
        procs.start(["-m", "clusterspace.io.ros2.robot_node", "spacecraft-3", "--index",
                             "0", "--namespace", "/craft", "--domain-id", str(domain),
                             "--duration", "120", "--log", str(log)], tmp_path / "robot.out")
        assert wait_for(lambda: ep.matched_robots() == [True] and ep.poll(), 60), \
            (tmp_path / "robot.out").read_text()
        drive((0.0, 0.0, 0.5), (0.3, 0.0, 0.0), 2.5)  # climb, roll
        drive((0.0, 0.0, math.nan), (0.0, 0.0, 0.0), 0.3)
        drive((0.0, 0.0, 0.0), (0.0, 0.0, 2.0), 0.3)  # 2 rad/s: beyond the 30 deg/s
        drive((0.3, 0.0, 0.0), (0.0, 0.0, 0.1), 1.0)
        t_last = time.time()

        def settled() -> bool:
            vel = [d["velocity"] for d in entries() if "velocity" in d and d["wall"] > t_last]
            return len(vel) >= 5 and max(abs(v) for v in vel[-1]) < 1e-3

        assert wait_for(settled, 30, interval=0.2), entries()[-3:]
        t_settled = time.time()
        assert wait_for(lambda: any(d.get("wall", 0) > t_settled + 0.5 for d in entries()), 20)
        got = entries()
    finally:
        procs.close()
        ep.close()
    cmds = [d for d in got if "vx" in d]
    rejected = [d["rejected"] for d in cmds if "rejected" in d]
    assert "linear.z = nan: expected a finite number" in rejected, rejected
    assert any(r.startswith("|angular| = 2 rad/s: expected at most 0.524 rad/s")
               for r in rejected), rejected
    stderr = (tmp_path / "robot.out").read_text()
    assert "cmd_vel rejected (linear.z = nan: expected a finite number); stopping" in stderr
    poses = [(d["wall"], d["pose"], d["velocity"]) for d in got if "pose" in d]
    climb_start = cmds[0]["wall"]
    bad_start = next(d["wall"] for d in cmds if "rejected" in d)
    climbed = [p for w, p, _ in poses if climb_start <= w <= bad_start]
    assert climbed[-1][2] - climbed[0][2] > 0.3, climbed[::10]  # z went up
    assert abs(wrap_angle(climbed[-1][3] - climbed[0][3])) > 0.2  # rolled
    # a refused twist stops the robot: its speed falls while only bad twists come
    good_again = next(d["wall"] for d in cmds if d["wall"] > bad_start and "rejected" not in d)
    during = [v for w, _, v in poses if bad_start + 0.2 <= w <= good_again]
    assert during and np.linalg.norm(during[-1][:3]) < np.linalg.norm(during[0][:3]), during
    # the command timeout: 0.5 s after the last command, zero velocity, then standing still
    timeouts = [d["wall"] for d in got if d.get("timeout") and d["wall"] > cmds[-1]["wall"]]
    assert timeouts, got[-5:]
    assert 0.45 <= timeouts[0] - cmds[-1]["wall"] <= 0.5 + 0.5
    still = [(p, v) for w, p, v in poses if w >= t_settled]
    assert len(still) >= 3
    assert max(math.dist(p[:3], still[0][0][:3]) for p, _ in still) < 0.005
    assert all(max(abs(c) for c in v) < 1e-3 for _, v in still)


# ----------------------------------------------------------------------------- rejection
def test_bad_3d_odometry_is_rejected_and_good_3d_odometry_reaches_the_estimator(
        tmp_path, monkeypatch):
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from clusterspace.io.ros2.plant import Ros2Plant, Ros2PlantConfig
    from clusterspace.models import AttitudeReading, GPSFix3D
    from clusterspace.models.robots3d import RigidBodyRobot

    domain = fresh_domain()
    lines: list[str] = []
    config = Ros2PlantConfig(namespaces=("/bot",), domain_id=domain, state="odom", dof=6,
                             command_names=RigidBodyRobot.command_names,
                             bounds=VelocityBounds(linear=1.0, angular=0.5, dof="6dof"))
    plant = Ros2Plant(config, log=lines.append)
    procs = Procs()
    received = []
    try:
        inj = procs.start([str(SCRIPTS / "inject_state.py"), str(domain), "/bot", "3d"],
                          tmp_path / "inject.log")

        def done():
            received.extend(plant.sense(plant.now()))
            return inj.poll() is not None and len(plant.rejections) >= 6 and len(received) >= 4

        ok = wait_for(done, 40.0)
        assert ok, (plant.rejections, received, (tmp_path / "inject.log").read_text())
        with pytest.raises(ValueError, match=r"commands: expected shape \(1, 6\) \(vx, vy, vz"):
            plant.actuate(plant.now(), np.zeros((1, 4)))
    finally:
        procs.close()
        plant.close()
    fixes = [m for m in received if isinstance(m, GPSFix3D)]
    attitudes = [m for m in received if isinstance(m, AttitudeReading)]
    assert [(round(m.x, 6), round(m.z, 6)) for m in fixes] == [(1.0, 5.0), (1.4, 5.2)]
    for m in attitudes:
        assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.2, -0.3, 0.1), abs=1e-12)
    assert len(attitudes) == 2
    reasons = [r.reason for r in plant.rejections]
    assert len(reasons) == 6, reasons
    for needle in ("position not finite", "position jumped", "|v| = 40 m/s",
                   "|omega| = 30 rad/s", "velocity not finite", "orientation not finite"):
        assert any(needle in r for r in reasons), (needle, reasons)
    assert sum("rejected" in s for s in lines) == 6


# ----------------------------------------------------------------------------- stock ROS 2
@pytest.fixture
def host():
    h = RosHost()
    yield h
    h.close()


def test_rclpy_flies_a_4dof_robot_and_reads_its_3d_odometry(tmp_path, host):
    """A stock rclpy node sends a 3-D Twist (climb, yaw, and roll/pitch rates a 4-DOF robot
    ignores) to a simulated multirotor and reads its 3-D Odometry back."""
    log = tmp_path / "robot.jsonl"
    host.start_robot_node(["drones-3", "--index", "0", "--namespace", "/drone1", "--duration",
                           "120", "--log", str(log)], tmp_path / "robot.out")
    flyer = host.start_rclpy("rclpy_flyer.py", ["/drone1", "3", "0.4", "0.5", "0.3", "0.3",
                                                "0.4"], tmp_path / "flyer.log")
    assert flyer.wait(150) == 0, (tmp_path / "flyer.log").read_text() + \
        (tmp_path / "robot.out").read_text()
    lines = [x for x in (tmp_path / "flyer.log").read_text().splitlines() if x.startswith("{")]
    assert lines, (tmp_path / "flyer.log").read_text()
    r = json.loads(lines[-1])
    first, last = r["first"], r["last"]
    assert r["count"] > 20, r
    assert last["frame_id"] == "map" and last["child_frame_id"] == "drone1/base_link"
    # 3-D pose: climbed (0.5 m/s for 3 s, less the velocity loop's lag and any stop by the
    # command timeout on a loaded machine), turned left, stayed level.
    dz = last["position"][2] - first["position"][2]
    assert 0.4 < dz < 1.6, r
    q0, q1 = (Quaternion(*d["quaternion"]) for d in (first, last))
    y0 = euler_from_quaternion(q0)[2]
    r1, p1, y1 = euler_from_quaternion(q1)
    assert 0.3 < wrap_angle(y1 - y0) < 1.3, (y0, y1)
    assert abs(r1) < 1e-9 and abs(p1) < 1e-9  # roll/pitch rates ignored by a 4-DOF body
    # the twist: climb rate and yaw rate in the body frame, no roll/pitch rate
    assert 0.3 < r["peak"]["linear_z"] <= 0.5 + 1e-9 and 0.3 < r["peak"]["angular_z"] <= 0.4001
    assert r["peak"]["angular_x"] == 0.0
    # roll and pitch are not estimated by a 4-DOF robot: 1e6 in the covariance
    assert last["pose_cov_diag"][3] == last["pose_cov_diag"][4] == 1e6
    assert 0 < last["pose_cov_diag"][2] < 0.01
    cmds = [d for d in read_jsonl(log) if "vz" in d]
    assert any(abs(d["vz"] - 0.5) < 1e-12 and abs(d["wx"] - 0.3) < 1e-12 for d in cmds)


# ----------------------------------------------------------------------------- cluster topics
def test_cluster_topics_carry_the_3d_cluster_frame_and_robot_poses(monkeypatch):
    """/tf and /cluster/estimated_pose of a 6-DOF cluster: position with zc, the quaternion
    of (rollc, pitchc, yawc), each robot's full 3-D pose; a /goal_pose keeps zc."""
    monkeypatch.setenv("CYCLONEDDS_URI", loopback_env()["CYCLONEDDS_URI"])
    from types import SimpleNamespace

    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from clusterspace.io.ros2 import msgs
    from clusterspace.io.ros2.cluster_topics import ClusterTopics
    from clusterspace.io.ros2.conventions import default_qos

    cl = cs.cluster("triangle3_6dof")
    values = {"xc": 1.0, "yc": 2.0, "zc": 10.0, "yawc": 0.4, "pitchc": -0.2, "rollc": 0.3,
              "p": 8.0, "q": 8.0, "beta": 1.0}
    C = np.array([values.get(v, 0.0) for v in cl.cluster_vars])
    R = np.asarray(cl.inverse(C), dtype=float)
    dp = DomainParticipant(fresh_domain())
    ct = ClusterTopics(dp, cl, ["/craft1", "/craft2", "/craft3"], on_estop=lambda r: None,
                       on_resume=lambda: None)
    q = default_qos()
    try:
        tf = DataReader(dp, Topic(dp, "rt/tf", msgs.TFMessage, qos=q), qos=q)
        pose = DataReader(dp, Topic(dp, "rt/cluster/estimated_pose", msgs.PoseStamped, qos=q),
                          qos=q)
        goal = DataWriter(dp, Topic(dp, "rt/goal_pose", msgs.PoseStamped, qos=q), qos=q)
        rec = SimpleNamespace(C_des=C, dC_des=np.zeros_like(C), C_hat=C, R_hat=R)
        got: dict = {}

        def received() -> bool:
            ct.publish_tick(rec, 1_800_000_000.0)
            for m in tf.take(N=10):
                got.update({t.child_frame_id: t.transform for t in m.transforms})
            for m in pose.take(N=10):
                got["pose"] = m.pose
            return "pose" in got and "craft3/base_link_estimate" in got

        assert wait_for(received, 20, interval=0.1), got
        want_q = quaternion_from_euler(0.3, -0.2, 0.4)
        for p, o in ((got["pose"].position, got["pose"].orientation),
                     (got["cluster"].translation, got["cluster"].rotation)):
            assert (p.x, p.y, p.z) == pytest.approx((1.0, 2.0, 10.0))
            assert (o.x, o.y, o.z, o.w) == pytest.approx((want_q.x, want_q.y, want_q.z,
                                                           want_q.w))
        for i in range(3):
            t = got[f"craft{i + 1}/base_link_estimate"]
            x, y, z, roll, pitch, yaw = R[6 * i: 6 * i + 6]
            assert (t.translation.x, t.translation.y, t.translation.z) == pytest.approx(
                (x, y, z))
            assert np.allclose(rotation_from_quaternion(t.rotation),
                               rotation_matrix(roll, pitch, yaw), atol=1e-12)
        assert wait_for(lambda: bool(goal.get_matched_subscriptions()), 20)
        goal.write(msgs.PoseStamped(msgs.Header(frame_id="map"), msgs.Pose(
            msgs.Point(3.0, -1.0, 0.0), quaternion_from_yaw(1.0))))
        sp = []
        assert wait_for(lambda: sp.append(ct.take_setpoint()) or sp[-1] is not None, 20), \
            ct.events
        new = dict(zip(cl.cluster_vars, sp[-1], strict=True))
        assert (new["xc"], new["yc"], new["yawc"]) == pytest.approx((3.0, -1.0, 1.0))
        assert (new["zc"], new["pitchc"], new["rollc"]) == pytest.approx((10.0, -0.2, 0.3))
    finally:
        ct.close()
