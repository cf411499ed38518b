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


@pytest.mark.parametrize("make", [lambda n: HolonomicRobot(n),
                                  lambda n: DifferentialDriveRobot(n, lookahead=0.4)])
def test_adapter_compiled_loop_equals_its_numpy_reference(make):
    from clusterspace.models import robots

    n = 40
    robot = make(n)
    rng = np.random.default_rng(7)
    pose = rng.normal(size=(n, 3)) * 4.0
    dR = rng.normal(size=3 * n)
    dR[[5, 31, 62]] = [np.nan, np.inf, -np.inf]  # non-finite velocities command 0
    model = "holonomic" if isinstance(robot, HolonomicRobot) else "diff_drive"
    fast = robot.command(pose, dR)  # float64 arrays: the compiled loop where numba is
    if robots._command_kernel(model):
        assert robots._compiled_command(n, pose, dR, fast.shape[1], model,
                                        *(() if model == "holonomic" else (0.4,))) is not None
    reference = robot.command(pose.tolist(), dR.tolist())  # lists: the numpy path
    assert fast.shape == reference.shape == (n, 3 if model == "holonomic" else 2)
    assert np.isfinite(fast).all()
    np.testing.assert_allclose(fast, reference, rtol=1e-13, atol=1e-13)
    with pytest.raises(ValueError, match="pose"):  # a non-finite pose is refused by name
        robot.command(np.full((n, 3), np.nan), dR)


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


# ------------------------------------------------------------------ many robots at once
def test_batched_sensors_over_many_robots_match_their_definition():
    """One poll samples every robot that is due, in one batch: per-axis noise sigma, the
    rate, dropouts and outage windows are what the sensors' parameters say, robot by robot."""
    from clusterspace.models.sensors import MeasurementBatch

    n, T, dt = 400, 20.0, 0.01
    truth = np.column_stack([np.arange(n, dtype=float), -np.arange(n, dtype=float),
                             np.linspace(-3.0, 3.0, n)])
    vel = np.column_stack([np.full(n, 0.5), np.zeros(n), np.full(n, 0.1)])
    gps = GPS(rate_hz=5, cep_m=0.95, dropout=0.2, outages=[(5.0, 8.0)])
    comp = Compass(rate_hz=10, sigma_rad=0.05, bias_rad=0.02)
    odo = Odometry(rate_hz=20, sigma_v=0.03, sigma_omega=0.01, scale=1.1)
    rng = np.random.default_rng(7)
    got = {GPSFix: [], CompassReading: [], OdometryReading: []}
    for k in range(round(T / dt) + 1):
        for sensor in (gps, comp, odo):
            for b in sensor.poll_batch(k * dt, truth, vel, rng):
                assert isinstance(b, MeasurementBatch) and b.kind is sensor.kind
                assert len(np.unique(b.robot)) == len(b)  # each robot at most once a batch
                got[b.kind].append(b)
    fixes = got[GPSFix]
    t = np.concatenate([np.full(len(b), b.t) for b in fixes])
    robot = np.concatenate([b.robot for b in fixes])
    xy = np.concatenate([b.values for b in fixes])
    assert not np.any((t >= 5.0) & (t < 8.0))  # silent in the outage
    # 5 Hz for the 17 s outside the outage, less 20 % dropouts, per robot
    per_robot = np.bincount(robot, minlength=n) / 17.0
    assert per_robot.mean() == pytest.approx(5 * 0.8, rel=0.02)
    err = xy - truth[robot, :2]
    assert err.std(axis=0) == pytest.approx([cep_to_sigma(0.95)] * 2, rel=0.03)
    assert np.abs(err.mean(axis=0)).max() < 0.02
    # each robot's fixes are whole periods apart (dropouts and the outage remove samples)
    for i in (0, n // 2, n - 1):
        gaps = np.diff(np.sort(t[robot == i])) * 5.0
        assert np.allclose(gaps, np.round(gaps), atol=0.06) and gaps.min() > 0.9
    yaw = np.concatenate([b.values[:, 0] for b in got[CompassReading]])
    rc = np.concatenate([b.robot for b in got[CompassReading]])
    assert len(yaw) == pytest.approx(10 * T * n, rel=0.01)
    e = cs.wrap_angle(yaw - truth[rc, 2] - 0.02)
    assert e.std() == pytest.approx(0.05, rel=0.03) and abs(e.mean()) < 0.003
    ov = np.concatenate([b.values for b in got[OdometryReading]])
    assert len(ov) == pytest.approx(20 * T * n, rel=0.01)
    assert ov[:, 0].mean() == pytest.approx(0.55, abs=0.002)  # scale 1.1
    assert ov[:, 0].std() == pytest.approx(0.03, rel=0.03)
    assert ov[:, 1].std() == pytest.approx(0.01, rel=0.03)
    assert not ov[:, 2].any()  # no lateral velocity: no lateral reading


def test_poll_is_poll_batch_as_records():
    """The per-robot records are the batches row by row, with the same draws."""
    truth = np.array([[0.0, 0.0, 0.1], [5.0, 5.0, -1.0], [1.0, 2.0, 3.0]])
    vel = np.array([[0.3, 0.1, 0.05], [0.2, 0.0, 0.0], [0.0, 0.0, 0.2]])
    for make in (lambda: GPS(dropout=0.1, latency_s=0.2), lambda: Compass(dropout=0.1),
                 lambda: Odometry(latency_s=0.03)):
        a, b = make(), make()
        ra, rb = np.random.default_rng(3), np.random.default_rng(3)
        for k in range(500):
            recs = a.poll(k * 0.01, truth, vel, ra)
            batches = b.poll_batch(k * 0.01, truth, vel, rb)
            assert recs == [m for bt in batches for m in bt.records()]


def _random_stream(n, ticks, seed, dt=0.1):
    """Per tick: (t, per-robot records) of GPS (some late), compass, odometry and poses."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(ticks):
        t = k * dt
        recs = []
        for i in range(n):
            if rng.random() < 0.5:
                late = rng.choice([0.0, 0.0, 0.05, 0.35, 0.95, 5.0])  # 5 s: older than the history
                recs.append(GPSFix(i, t - late, 0.3 * t + i + rng.normal(0, 0.5),
                                   rng.normal(0, 0.5)))
            if rng.random() < 0.6 and k > 2:
                recs.append(CompassReading(i, t - rng.choice([0.0, 0.1]),
                                           float(rng.normal(0, 0.2) + (8 if i % 2 else 0))))
            if rng.random() < 0.4 and i % 3 == 0:
                recs.append(OdometryReading(i, t, 0.3 + rng.normal(0, 0.02), rng.normal(0, 0.1),
                                            vy=float(rng.normal(0, 0.1)) if i % 2 else 0.0))
            if rng.random() < 0.05:
                recs.append(PoseReading(i, t - rng.choice([0.0, 0.2]), 0.3 * t + i, 0.0, 0.1))
            if rng.random() < 0.02:
                recs.append(GPSFix(i, t, 50.0, 50.0))  # an outlier for the gate
        rng.shuffle(recs)  # the robots' records interleaved any way
        out.append((t, recs))
    return out


@pytest.mark.parametrize("make", [
    lambda n: FusedEstimator(n, history_s=1.0, coast_after=0.3),
    lambda n: RawEstimator(n, position_timeout=0.5),
])
def test_estimator_over_batches_equals_one_filter_per_robot(make):
    """The vectorised estimator fed all robots at once (as batches, or as per-robot records)
    gives, robot by robot, what a separate one-robot estimator gives on that robot's records:
    late fixes, gating, first headings before positions, poses, odometry and commands."""
    from clusterspace.models.sensors import batches_of

    n = 7
    batched, records = make(n), make(n)
    alone = [make(1) for _ in range(n)]
    fused = isinstance(batched, FusedEstimator)
    cmd_rng = np.random.default_rng(11)
    for t, recs in _random_stream(n, 120, seed=5):
        # stable sort by stamp, then batches of one kind and stamp (what the plant delivers)
        in_order = sorted(recs, key=lambda m: m.t)
        R_b = batched.update(t, batches_of(in_order))
        R_r = records.update(t, recs)
        R_a = [alone[i].update(t, [type(m)(0, *[getattr(m, f) for f in m.__slots__[1:]])
                                   for m in recs if m.robot == i]) for i in range(n)]
        if fused:
            assert np.array_equal(R_b, R_r, equal_nan=True)
        else:
            # arrival order decides between equal stamps: the records keep theirs
            R_b = batched.update(t, recs)
        np.testing.assert_allclose(R_r, np.concatenate(R_a), rtol=0, atol=1e-12)
        for a, b in ((records.age(t), [e.age(t)[0] for e in alone]),):
            np.testing.assert_array_equal(a, b)
        assert records.ready == all(e.ready for e in alone)
        faults = [e.fault(t) for e in alone]
        f = records.fault(t)
        assert (f is None) == all(x is None for x in faults)
        if fused:
            np.testing.assert_allclose(records.covariance(),
                                       np.concatenate([e.covariance() for e in alone]),
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(records.position_sigma(),
                                       np.concatenate([e.position_sigma() for e in alone]),
                                       rtol=0, atol=1e-12)
            V = cmd_rng.normal(0, 0.3, (n, 3))
            for e in (batched, records):
                e.command(t, V)
            for i, e in enumerate(alone):
                e.command(t, V[i:i + 1])
    assert records.ready


@pytest.mark.parametrize("kind", ["fused", "raw"])
def test_estimator_gives_what_the_per_robot_filters_gave(kind):
    """The same stream as above, against the outputs of the estimators written robot by robot
    (plain floats, before they held their state as arrays), stored in tests/data (see
    estimators_per_robot_reference.py there): estimates, covariances, ages and faults."""
    import json
    from pathlib import Path

    ref = json.loads((Path(__file__).parent / "data" / "estimators_per_robot_reference.json")
                     .read_text())[kind]
    n = 7
    # (the reference filters never re-acquired a robot the gate had lost; in this stream robot
    # 1's filter takes an outlier at t = 2.3 s while still uncertain, then rejects every true
    # fix: tests/test_estimator_faults.py has the re-acquisition that ends that)
    est = (FusedEstimator(n, history_s=1.0, coast_after=0.3, reacquire_after=None)
           if kind == "fused" else RawEstimator(n, position_timeout=0.5))
    cmd_rng = np.random.default_rng(11)
    faults = set()
    for (t, recs), row in zip(_random_stream(n, 120, seed=5), ref, strict=True):
        R = est.update(t, recs)
        want = np.array([np.nan if x is None else x for x in row["R"]])
        np.testing.assert_allclose(R, want, rtol=0, atol=1e-9)
        assert est.fault(t) == row["fault"]
        faults.add(row["fault"])
        age = est.age(t)
        np.testing.assert_allclose(np.where(np.isfinite(age), age, np.nan),
                                   [np.nan if a is None else a for a in row["age"]], atol=1e-12)
        if kind == "fused":
            if "cov" in row:
                cov = np.nan_to_num(est.covariance(), nan=-1.0).reshape(n, 9)
                np.testing.assert_allclose(cov, row["cov"], rtol=0, atol=1e-9)
            est.command(t, cmd_rng.normal(0, 0.3, (n, 3)))
    assert None in faults and len(faults) > 1  # fit and unfit both occurred
