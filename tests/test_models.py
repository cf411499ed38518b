"""Tests of the models layer: robots and adapters, sensors, estimators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import clusterspace as cs
from clusterspace.control import CircleTrajectory, ClusterController, Gains, Regulation
from clusterspace.models import (
    GPS,
    Compass,
    CompassReading,
    DifferentialDriveRobot,
    FusedEstimator,
    GPSFix,
    HolonomicRobot,
    Odometry,
    OdometryReading,
    PoseReading,
    RawEstimator,
    cep_to_sigma,
    uncontrollable_variables,
)

TRI = cs.cluster("triangle3")
LINE = cs.cluster("line2")


# ------------------------------------------------------------------ robots
@settings(max_examples=40, deadline=None)
@given(
    cmds=st.lists(
        st.tuples(st.floats(-3, 3), st.floats(-10, 10)), min_size=1, max_size=15
    ),
    th0=st.floats(-math.pi, math.pi),
    tau=st.floats(0.0, 0.5),
)
def test_diff_drive_never_moves_sideways_and_respects_limits(cmds, th0, tau):
    robot = DifferentialDriveRobot(2, tau=tau, max_speed=0.8, max_turn_rate=1.5, max_accel=1.0,
                                   max_angular_accel=4.0, max_step=0.01)
    s = robot.initial_state([[0, 0, th0], [1, 1, -th0]])
    h = 0.01
    for v, w in cmds:
        for _ in range(5):  # one internal step per call: check each step
            prev = s
            s = robot.step(s, [[v, w], [-v, 0.5 * w]], h)
            # body-frame lateral velocity is zero
            assert np.all(s.velocity[:, 1] == 0.0)
            # the displacement lies along the mid-step heading (an arc tangent to the heading)
            d = s.pose[:, :2] - prev.pose[:, :2]
            thm = prev.pose[:, 2] + 0.5 * h * s.velocity[:, 2]
            lateral = -np.sin(thm) * d[:, 0] + np.cos(thm) * d[:, 1]
            assert np.abs(lateral).max() < 1e-12
            assert np.abs(s.velocity[:, 0]).max() <= 0.8 + 1e-12
            assert np.abs(s.velocity[:, 2]).max() <= 1.5 + 1e-12
            assert np.abs(s.velocity[:, 0] - prev.velocity[:, 0]).max() <= 1.0 * h + 1e-12
            assert np.abs(s.velocity[:, 2] - prev.velocity[:, 2]).max() <= 4.0 * h + 1e-12


def test_diff_drive_first_order_velocity_loop():
    robot = DifferentialDriveRobot(1, tau=0.2, max_accel=None)
    s = robot.initial_state([0, 0, 0])
    s = robot.step(s, [[0.5, 0.0]], 0.2)  # one time constant
    assert s.velocity[0, 0] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-9)
    s = robot.step(s, [[0.5, 0.0]], 2.0)
    assert s.velocity[0, 0] == pytest.approx(0.5, rel=1e-4)
    # a NaN command stops the robot rather than being integrated
    s = robot.step(s, [[np.nan, np.inf]], 5.0)
    assert np.isfinite(s.pose).all() and abs(s.velocity[0, 0]) < 1e-6


def test_lookahead_point_follows_command_exactly():
    L = 0.4
    robot = DifferentialDriveRobot(1, lookahead=L, tau=0.0, max_speed=10, max_turn_rate=100,
                                   max_accel=None, max_step=1e-4)
    s = robot.initial_state([1.0, 2.0, 0.7])
    dR = np.array([0.3, -0.2, 5.0])  # thdot is ignored
    p0 = robot.lookahead_points(s.pose)
    dt = 1e-3
    s = robot.step(s, robot.command(s.pose, dR), dt)
    p1 = robot.lookahead_points(s.pose)
    assert np.allclose((p1 - p0) / dt, dR[:2], atol=1e-3)


def test_diff_drive_cluster_regulates_with_adapter():
    # noise-free closed loop: 2 diff-drive robots, Fig. 6 style step in size and heading
    robot = DifferentialDriveRobot(2, lookahead=0.3)
    unc = uncontrollable_variables(LINE, robot)
    assert unc == ("phi1", "phi2")
    ctrl = ClusterController(LINE, Gains(kp={"xc": 0.5, "yc": 0.5, "thc": 0.5, "d": 0.5}),
                             uncontrolled=unc)
    reg = Regulation(LINE, {"d": 2.0, "thc": math.pi / 2}, steps=[(5.0, {"d": 5.0, "thc": 0.0})])
    s = robot.initial_state(LINE.inverse([0, 0, math.pi / 2, 0, 0, 2.0]))
    cst = ctrl.initial_state()
    dt = 0.1
    for k in range(600):
        C_des, dC_des = reg(k * dt)
        dR, cst, _ = ctrl.step(cst, LINE.forward(s.R()), C_des, dC_des, dt)
        s = robot.step(s, robot.command(s.pose, dR), dt)
    C = LINE.forward(s.R())
    assert abs(C[5] - 5.0) < 1e-2 and abs(cs.wrap_angle(C[2])) < 1e-2
    assert np.hypot(C[0], C[1]) < 1e-2


def test_holonomic_adapter_and_limits():
    robot = HolonomicRobot(3, max_speed=0.5, max_turn_rate=0.2)
    s = robot.initial_state(np.zeros(9))
    dR = np.array([1, 0, 1, 0, 1, 0, 0.1, 0.1, 0])
    s = robot.step(s, robot.command(s.pose, dR), 1.0)
    assert np.hypot(*s.pose[0, :2]) <= 0.5 + 1e-12 and s.pose[0, 2] == pytest.approx(0.2)
    assert np.allclose(s.pose[2], [0.1, 0.1, 0.0])  # under the limits: moved exactly as asked
    assert np.hypot(s.velocity[:, 0], s.velocity[:, 1]).max() <= 0.5 + 1e-12
    assert np.abs(s.velocity[:, 2]).max() <= 0.2 + 1e-12
    assert uncontrollable_variables(TRI, robot) == ()


def test_holonomic_tracks_world_velocity_while_turning():
    robot = HolonomicRobot(1, max_step=1e-3)
    s = robot.initial_state([0, 0, 0])
    for _ in range(100):  # keep re-adapting as the heading turns
        s = robot.step(s, robot.command(s.pose, [0.2, 0.1, 1.0]), 0.01)
    assert np.allclose(s.pose[0, :2], [0.2, 0.1], atol=1e-3)
    assert s.pose[0, 2] == pytest.approx(1.0)


def test_robot_input_validation():
    with pytest.raises(ValueError, match="lookahead"):
        DifferentialDriveRobot(2, lookahead=0)
    with pytest.raises(ValueError, match="pose"):
        DifferentialDriveRobot(2).initial_state(np.zeros(5))
    with pytest.raises(ValueError, match="n"):
        HolonomicRobot(0)


# ------------------------------------------------------------------ sensors
def poll_run(sensor, T, dt, pose, velocity=None, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(round(T / dt) + 1):
        out += sensor.poll(k * dt, pose, velocity, rng)
    return out


def test_gps_cep_and_sigma_statistics():
    gps = GPS(rate_hz=5, cep_m=0.95)
    truth = np.array([[3.0, -2.0, 0.0]])
    fixes = poll_run(gps, 2000.0, 0.1, truth)
    assert len(fixes) == pytest.approx(5 * 2000, abs=2)
    err = np.array([[f.x - 3.0, f.y + 2.0] for f in fixes])
    within = np.mean(np.hypot(err[:, 0], err[:, 1]) <= 0.95)
    assert within == pytest.approx(0.5, abs=0.015)  # CEP: half of the fixes within it
    assert err.std(axis=0) == pytest.approx([0.95 / 1.1774] * 2, rel=0.03)
    assert np.abs(err.mean(axis=0)).max() < 0.03
    assert cep_to_sigma(0.95) == pytest.approx(0.95 / 1.1774, rel=1e-4)


def test_sensors_deterministic_for_a_seed():
    truth = np.array([[0.0, 0.0, 0.1], [5.0, 5.0, -1.0]])
    vel = np.array([[0.3, 0.0, 0.05], [0.2, 0.0, 0.0]])
    for make in (lambda: GPS(dropout=0.1, latency_s=0.2), lambda: Compass(dropout=0.1),
                 lambda: Odometry()):
        a = poll_run(make(), 20.0, 0.01, truth, vel, seed=42)
        b = poll_run(make(), 20.0, 0.01, truth, vel, seed=42)
        c = poll_run(make(), 20.0, 0.01, truth, vel, seed=43)
        assert a == b and a != c


def test_gps_latency_and_dropout():
    gps = GPS(rate_hz=5, cep_m=0.0, latency_s=0.3, dropout=0.25, stagger=False)
    rng = np.random.default_rng(3)
    arrivals = []
    for k in range(40001):
        t = k * 0.01
        for f in gps.poll(t, [[t, 0.0, 0.0]], None, rng):
            arrivals.append((t, f))
    # each fix arrives latency_s after it was measured, and measured the truth at its stamp
    assert all(abs(t - f.t - 0.3) < 1e-6 and abs(f.x - f.t) < 1e-9 for t, f in arrivals)
    assert len(arrivals) / (5 * 400) == pytest.approx(0.75, abs=0.03)


def test_compass_and_odometry_noise():
    comp = Compass(rate_hz=10, sigma_rad=math.radians(5))
    rs = poll_run(comp, 500.0, 0.1, np.array([[0, 0, math.pi - 0.01]]))
    err = np.array([cs.wrap_angle(r.yaw - (math.pi - 0.01)) for r in rs])
    assert all(-math.pi < r.yaw <= math.pi for r in rs)  # wrapped across +-pi
    assert err.std() == pytest.approx(math.radians(5), rel=0.05)
    odo = Odometry(rate_hz=20, sigma_v=0.02, sigma_omega=0.01, scale=1.1, omega_bias=0.05)
    rs = poll_run(odo, 200.0, 0.05, np.zeros((1, 3)), np.array([[0.5, 0.0, 0.2]]))
    v = np.array([r.v for r in rs])
    w = np.array([r.omega for r in rs])
    assert v.mean() == pytest.approx(0.55, abs=0.003) and v.std() == pytest.approx(0.02, rel=0.1)
    assert w.mean() == pytest.approx(0.25, abs=0.002) and w.std() == pytest.approx(0.01, rel=0.1)
    assert all(r.vy == 0.0 for r in rs)


def test_sensor_parameter_validation():
    with pytest.raises(ValueError, match="rate_hz"):
        GPS(rate_hz=-1)
    with pytest.raises(ValueError, match="cep_m"):
        GPS(cep_m=-0.1)
    with pytest.raises(ValueError, match="dropout"):
        Compass(dropout=1.5)
    with pytest.raises(ValueError, match="latency_s"):
        Odometry(latency_s=-1)


# ------------------------------------------------------------------ estimators
def test_raw_estimator_latest_fix_and_age():
    est = RawEstimator(2)
    R = est.update(1.0, [GPSFix(0, 1.0, 1, 2), CompassReading(0, 1.0, 0.5),
                         PoseReading(1, 0.9, 5, 6, 4.0)])
    assert R.tolist() == [1, 2, 0.5, 5, 6, pytest.approx(4.0 - 2 * math.pi)]
    assert est.ready
    R = est.update(2.0, [GPSFix(0, 1.8, 3, 4), GPSFix(0, 1.5, 9, 9)])  # older one ignored
    assert R[:2].tolist() == [3, 4]
    assert est.age(2.0).tolist() == pytest.approx([1.0, 1.1])
    with pytest.raises(ValueError, match="robot"):
        est.update(2.0, [GPSFix(5, 2.0, 0, 0)])


def drive(estimators, T=120.0, seed=5, gps=None, odometry=True, feed_command=False):
    """Two diff-drive robots on curvy paths with paper noise; per-estimator MSE of (x, y, th)."""
    rng = np.random.default_rng(seed)
    robot = DifferentialDriveRobot(2)
    s = robot.initial_state([[0, 0, 0], [5, 0, 1.0]])
    gps = gps or GPS(5, 0.95)
    comp, odo = Compass(10, math.radians(5)), Odometry(20, 0.02, 0.02)
    errs = {k: [] for k in estimators}
    dt, sub = 0.1, 10
    meas = []
    for k in range(int(T / dt)):
        t = k * dt
        cmd = np.array([[0.5, 0.3 * math.sin(0.1 * t)], [0.4, -0.2 * math.cos(0.13 * t)]])
        for name, est in estimators.items():
            R = est.update(t, meas)
            if feed_command and hasattr(est, "command"):
                est.command(t, cmd)
            if t > 10:
                e = R - s.R()
                e[2::3] = cs.wrap_angle(e[2::3])
                errs[name].append(e)
        meas = []
        for j in range(sub):
            s = robot.step(s, cmd, dt / sub)
            tj = t + (j + 1) * dt / sub
            meas += gps.poll(tj, s.pose, s.velocity, rng) + comp.poll(tj, s.pose, s.velocity, rng)
            if odometry:
                meas += odo.poll(tj, s.pose, s.velocity, rng)
    return {k: np.mean(np.square(v), axis=0) for k, v in errs.items()}


def test_fused_estimator_much_better_than_raw():
    mse = drive({"raw": RawEstimator(2), "fused": FusedEstimator(2)})
    pos_raw = mse["raw"][[0, 1, 3, 4]].mean()
    pos_fused = mse["fused"][[0, 1, 3, 4]].mean()
    assert pos_raw == pytest.approx(cep_to_sigma(0.95) ** 2, rel=0.2)  # the GPS noise itself
    assert pos_fused < pos_raw / 20
    assert mse["fused"][[2, 5]].mean() < mse["raw"][[2, 5]].mean() / 10


def test_fused_estimator_without_odometry_uses_commands():
    mse = drive({"raw": RawEstimator(2), "fused": FusedEstimator(2)}, T=80.0, odometry=False,
                feed_command=True)
    assert mse["fused"][[0, 1, 3, 4]].mean() < mse["raw"][[0, 1, 3, 4]].mean() / 5


def test_fused_estimator_handles_latency():
    lat = GPS(5, 0.95, latency_s=0.5)
    mse = drive({"fused": FusedEstimator(2)}, T=80.0, gps=lat)
    mse0 = drive({"fused": FusedEstimator(2)}, T=80.0)
    # the late fixes are fused against the past state: no lag error appears
    assert mse["fused"][[0, 1, 3, 4]].mean() < 2 * mse0["fused"][[0, 1, 3, 4]].mean() + 0.01


def test_fused_estimator_ready_and_deterministic():
    est = FusedEstimator(1)
    assert not est.ready and np.isnan(est.update(0.0, [])).all()
    est.update(0.0, [CompassReading(0, 0.0, 1.0)])
    assert not est.ready
    R = est.update(0.1, [GPSFix(0, 0.1, 2.0, 3.0)])
    assert est.ready and R.tolist() == [2.0, 3.0, 1.0]
    est.update(0.2, [OdometryReading(0, 0.2, 1.0, 0.0)])
    assert np.isfinite(est.covariance()).all()
    a = drive({"f": FusedEstimator(2)}, T=30.0, seed=9)["f"]
    b = drive({"f": FusedEstimator(2)}, T=30.0, seed=9)["f"]
    assert np.array_equal(a, b)


def test_fused_circle_tracking_beats_paper_by_ten():
    """A short Fig. 7 run: 3 diff-drive robots, paper sensors, fused estimator, P+FF."""
    PAPER = np.array([0.504, 0.464, 0.038, 1.589, 1.224, 0.031])
    rng = np.random.default_rng(11)
    circ = CircleTrajectory(TRI, diameter=10, speed=0.2, rotation_rate=math.radians(1.5),
                            fixed={"p": 10, "q": 10, "beta": math.pi / 2})
    robot = DifferentialDriveRobot(3)
    ctrl = ClusterController(TRI, Gains(kp={v: 0.5 for v in ("xc", "yc", "thc", "p", "q", "beta")}),
                             uncontrolled=uncontrollable_variables(TRI, robot))
    C0, dC0 = circ(0.0)
    R0 = TRI.inverse(C0).reshape(3, 3)
    v0 = TRI.robot_velocity(C0, dC0).reshape(3, 3)
    R0[:, 2] = np.arctan2(v0[:, 1], v0[:, 0])
    s = robot.initial_state(R0)
    gps, comp, odo = GPS(5, 0.95), Compass(10, math.radians(5)), Odometry()
    est = FusedEstimator(3)
    cst = ctrl.initial_state()
    errs, meas = [], []
    dt = 0.1
    for k in range(900):
        t = k * dt
        R_hat = est.update(t, meas)
        meas = []
        C_des, dC_des = circ(t)
        C_hat = TRI.forward(R_hat) if est.ready else np.full(9, np.nan)
        dR, cst, _ = ctrl.step(cst, C_hat, C_des, dC_des, dt)
        cmd = robot.command(R_hat.reshape(3, 3) if est.ready else s.pose, dR)
        if t >= 20:
            e = C_des - TRI.forward(s.R())
            e[TRI.angle_mask] = cs.wrap_angle(e[TRI.angle_mask])
            errs.append(e[[0, 1, 2, 6, 7, 8]])
        for j in range(10):
            s = robot.step(s, cmd, dt / 10)
            tj = t + (j + 1) * dt / 10
            for sensor in (gps, comp, odo):
                meas += sensor.poll(tj, s.pose, s.velocity, rng)
    mse_true = np.mean(np.square(errs), axis=0)
    assert np.all(mse_true < PAPER / 10)


def test_next_event_lets_a_simulator_skip_polls():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    vel = np.zeros((2, 3))
    full = poll_run(GPS(latency_s=0.13, dropout=0.1), 30.0, 0.01, truth, vel, seed=4)
    gps = GPS(latency_s=0.13, dropout=0.1)
    rng = np.random.default_rng(4)
    skipped, polls = [], 0
    for k in range(3001):
        t = k * 0.01
        if t + 1e-9 >= gps.next_event():
            skipped += gps.poll(t, truth, vel, rng)
            polls += 1
    assert skipped == full and polls < 600


def test_fused_prediction_with_lateral_odometry_and_commands():
    est = FusedEstimator(1)
    est.update(0.0, [GPSFix(0, 0.0, 0.0, 0.0), CompassReading(0, 0.0, math.pi / 2)])
    for k in range(1, 11):  # facing north, sliding left (west) at 1 m/s: a holonomic robot
        R = est.update(k * 0.1, [OdometryReading(0, k * 0.1, 0.0, 0.0, vy=1.0)])
    assert R[:2] == pytest.approx([-0.9, 0.0], abs=1e-9)
    est2 = FusedEstimator(1, odometry_timeout=0.5)
    est2.update(0.0, [GPSFix(0, 0.0, 0.0, 0.0), CompassReading(0, 0.0, 0.0)])
    est2.command(0.0, [[0.5, 0.0]])  # (v, omega): no odometry, the command predicts
    assert est2.update(2.0, [])[:2] == pytest.approx([1.0, 0.0])


def test_sensor_poll_rejects_bad_pose():
    with pytest.raises(ValueError, match="pose"):
        GPS().poll(0.0, np.zeros((2, 2)), None, np.random.default_rng(0))
    with pytest.raises(ValueError, match="velocity"):
        Odometry(stagger=False).poll(0.0, np.zeros((1, 3)), None, np.random.default_rng(0))
