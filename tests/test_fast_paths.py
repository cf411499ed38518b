"""The servo loop's plain-float fast paths give the same numbers as the array formulas.

:meth:`ClusterController.step`, the robot adapters and the raw estimator do their per-tick
arithmetic on Python floats for speed. These tests check them, value for value, against the
straightforward numpy form of the documented operations (module docstring of
:mod:`clusterspace.control.controller`), on random configurations that reach every branch:
PID with filtered derivative, integral bound and anti-windup, cluster-rate, robot speed and
turn-rate limits, the condition guard, dual-rate J^-1, extra terms, lost input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.control import ClusterController, CommandLimits, Gains, cluster_term, robot_term
from clusterspace.control.controller import ControllerState, StepInfo, TermContext
from clusterspace.models import DifferentialDriveRobot, HolonomicRobot, RawEstimator
from clusterspace.models.sensors import CompassReading, GPSFix, OdometryReading, PoseReading
from clusterspace.sim.record import TickRecord


def reference_step(ctrl: ClusterController, state, C_hat, C_des, dC_des, dt):
    """The tick in array form, operation for operation as the module docstring lists them."""
    cl = ctrl.cluster
    N = cl.size
    C_hat, C_des = np.asarray(C_hat, float), np.asarray(C_des, float)
    dC_des = np.zeros(N) if dC_des is None else np.asarray(dC_des, float)
    tick = state.tick + 1
    if not (np.isfinite(C_hat).all() and np.isfinite(C_des).all()):
        return np.zeros(N), (tick, state.integral, None), ("no input", math.inf, False, False, 0.0)
    if not np.isfinite(dC_des).all():
        dC_des = np.zeros(N)
    two_pi = 2 * math.pi * cl.angle_mask.astype(float)
    ctrl_f = ctrl.controlled.astype(float)
    e = C_des - C_hat
    e -= two_pi * np.round(e * (1.0 / (2 * math.pi)))
    e *= ctrl_f
    ff = ctrl_f if ctrl.feedforward else np.zeros(N)
    u = ff * dC_des + ctrl.kp * e
    de_f = state.de_filtered
    if (ctrl.kd > 0).any():
        if state.e_prev is None:
            de_f = np.zeros(N)
        else:
            de = e - state.e_prev
            de -= two_pi * np.round(de * (1.0 / (2 * math.pi)))
            de /= dt
            tau = ctrl.gains.d_filter_s
            alpha = dt / (tau + dt) if tau > 0 else 1.0
            de_f = de_f + alpha * (de - de_f)
        u = u + ctrl.kd * de_f
    integral = state.integral
    use_i = bool((ctrl.ki > 0).any())
    i_new = integral
    if use_i:
        u = u + ctrl.ki * integral
        ilim = np.full(N, math.inf)
        if ctrl.gains.i_limit is not None:
            ilim[:] = ctrl.gains.i_limit
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = np.where(ctrl.ki > 0, ilim / np.where(ctrl.ki > 0, ctrl.ki, 1.0), math.inf)
        i_new = np.clip(integral + e * dt, -bound, bound)
    for term in ctrl.cluster_terms:
        u = u + term(TermContext(cl, C_hat, C_des, dC_des, e, dt, tick))
    u_raw = u
    saturated = False
    rate = np.full(N, math.inf)
    for name, v in ctrl.limits.cluster_rate.items():
        rate[cl.index(name)] = v
    u = np.clip(u, -rate, rate)
    saturated = bool((u != u_raw).any())
    Ji, kappa = state.inverse_jacobian, state.condition
    if Ji is None or (tick - 1) % ctrl.jacobian_every == 0:
        Ji, kappa = ctrl.inverse.evaluate(cl, C_hat)
    guard, reason, scale = False, "", 1.0
    dR = Ji @ u
    if kappa > ctrl.condition_limit:
        scale = ctrl.condition_limit / kappa
        dR *= scale
        guard, reason = True, "ill-conditioned"
    for term in ctrl.robot_terms:
        dR = dR + term(TermContext(cl, C_hat, C_des, dC_des, e, dt, tick))
    s = 1.0
    lim = ctrl.limits
    blocks = dR.reshape(cl.n, cl.m)
    if lim.robot_speed is not None:
        v2 = float((blocks[:, :2] ** 2).sum(axis=1).max())
        if v2 > lim.robot_speed**2:
            s = lim.robot_speed / math.sqrt(v2)
    if lim.robot_turn_rate is not None:
        w = float(np.abs(blocks[:, 2]).max())
        if w * s > lim.robot_turn_rate:
            s = lim.robot_turn_rate / w
    if s < 1.0:
        dR *= s
        saturated = True
    scale *= s
    dC_cmd = u * scale if scale != 1.0 else u
    if use_i and (saturated or guard):
        cut = (np.abs(dC_cmd) < np.abs(u_raw) - 1e-12) & (np.sign(e) == np.sign(u_raw))
        i_new = np.where(cut, integral, i_new)
    return dR, (tick, i_new, e, de_f, Ji, kappa), (reason, kappa, saturated, guard, scale, dC_cmd)


def random_controller(rng: np.random.Generator, cl) -> ClusterController:
    names = cl.cluster_vars

    def pick() -> dict[str, float]:
        return {nm: float(rng.uniform(0.1, 2.0)) for nm in names if rng.random() < 0.7}

    kp = pick() or {names[0]: 1.0}
    gains = Gains(
        kp=kp,
        kd=pick() if rng.random() < 0.5 else {},
        ki=pick() if rng.random() < 0.5 else {},
        i_limit=float(rng.uniform(0.05, 1.0)) if rng.random() < 0.5 else None,
        d_filter_s=float(rng.choice([0.0, 0.3])),
    )
    limits = CommandLimits(
        robot_speed=float(rng.uniform(0.2, 2.0)) if rng.random() < 0.8 else None,
        robot_turn_rate=float(rng.uniform(0.2, 2.0)) if rng.random() < 0.5 else None,
        cluster_rate={nm: float(rng.uniform(0.05, 1.0)) for nm in names if rng.random() < 0.3},
    )
    terms = []
    if rng.random() < 0.3:
        terms.append(cluster_term(lambda ctx: 0.01 * ctx.error))
    if rng.random() < 0.3:
        terms.append(robot_term(lambda ctx: np.full(ctx.C_hat.shape, 0.02)))
    return ClusterController(
        cl, gains, feedforward=bool(rng.random() < 0.5), limits=limits,
        condition_limit=float(rng.choice([1e3, 20.0, 5.0])),
        jacobian_every=int(rng.choice([1, 1, 3])), extra_terms=terms,
        uncontrolled=[nm for nm in names if rng.random() < 0.2 and nm not in kp],
    )


@pytest.mark.parametrize("name", ["triangle3", "line2", "cross4"])
def test_controller_step_matches_array_form(name):
    rng = np.random.default_rng(11)
    cl = cs.cluster(name)
    N = cl.size
    seen = {"saturated": 0, "guard": 0, "no input": 0, "integral": 0}
    for _ in range(40):
        ctrl = random_controller(rng, cl)
        state = ctrl.initial_state()
        C = cl.forward(rng.uniform(-5, 5, N))
        for _ in range(15):
            C_hat = C + rng.normal(0, 0.3, N)
            C_des = C + rng.normal(0, 2.0, N)
            dC = rng.normal(0, 0.5, N) if rng.random() < 0.8 else None
            if rng.random() < 0.05:
                C_hat[0] = np.nan
            if dC is not None and rng.random() < 0.05:
                dC[1] = np.inf
            dR_ref, st_ref, info_ref = reference_step(ctrl, state, C_hat, C_des, dC, 0.1)
            dR, state, info = ctrl.step(state, C_hat, C_des, dC, 0.1)
            assert isinstance(state, ControllerState) and isinstance(info, StepInfo)
            np.testing.assert_array_equal(dR, dR_ref)
            assert state.tick == st_ref[0]
            np.testing.assert_array_equal(state.integral, st_ref[1])
            if info_ref[0] == "no input":
                seen["no input"] += 1
                assert info.reason == "no input" and state.e_prev is None
                continue
            np.testing.assert_array_equal(state.e_prev, st_ref[2])
            np.testing.assert_array_equal(state.de_filtered, st_ref[3])
            assert state.condition == st_ref[5]
            reason, kappa, saturated, guard, scale, dC_cmd = info_ref
            assert (info.reason, info.condition, info.saturated, info.guard_active) == (
                reason, kappa, saturated, guard)
            assert info.scale == scale
            np.testing.assert_array_equal(info.dC_cmd, dC_cmd)
            np.testing.assert_array_equal(info.error, st_ref[2])
            seen["saturated"] += saturated
            seen["guard"] += guard
            seen["integral"] += bool(np.any(state.integral))
    assert all(seen.values()), seen  # every branch was exercised


def test_frozen_results_stay_frozen():
    """The fast constructors make the same immutable records as the dataclass constructors."""
    import dataclasses

    cl = cs.cluster("line2")
    ctrl = ClusterController(cl, Gains(kp={"d": 1.0}))
    C = np.array([0, 0, 0, 0, 0, 1.0])
    _, state, info = ctrl.step(ctrl.initial_state(), C, C + 0.1, None, 0.1)
    assert state == ControllerState(*(getattr(state, f.name) for f in dataclasses.fields(state)))
    assert info == StepInfo(*(getattr(info, f.name) for f in dataclasses.fields(info)))
    for obj, attr in ((state, "tick"), (info, "reason")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, attr, 0)
    a = np.zeros(6)
    values = (1.0, a, a, a, a, a, a, np.zeros((2, 2)), 2.0, False, "", 0.5, True, cl)
    rec = TickRecord._of(*values)
    assert rec == TickRecord(*values)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.t = 2.0
    with pytest.raises(ValueError):
        TickRecord._of(*values[:-1])  # every field, or nothing


@pytest.mark.parametrize("robot_cls", [DifferentialDriveRobot, HolonomicRobot])
def test_adapters_match_array_form_and_validate(robot_cls):
    rng = np.random.default_rng(5)
    robot = robot_cls(4)
    for _ in range(50):
        P = rng.uniform(-4, 4, (4, 3))
        V = rng.normal(0, 1, (4, 3))
        c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
        fwd = c * V[:, 0] + s * V[:, 1]
        lat = -s * V[:, 0] + c * V[:, 1]
        if robot_cls is DifferentialDriveRobot:
            ref = np.column_stack([fwd, lat / robot.lookahead])
        else:
            ref = np.column_stack([fwd, lat, V[:, 2]])
        for pose, dR in ((P, V), (P.reshape(-1), V.reshape(-1)), (P.tolist(), V.tolist())):
            out = robot.command(pose, dR)
            assert out.shape == ref.shape and out.dtype == np.float64
            np.testing.assert_allclose(out, ref, rtol=1e-15, atol=1e-15)
    bad = P.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="pose: expected finite"):
        robot.command(bad, V)
    with pytest.raises(ValueError, match=r"pose: expected shape \(4, 3\)"):
        robot.command(P[:3], V)
    # a non-finite velocity request gives a zero command, never NaN
    V2 = V.copy()
    V2[0, 0] = np.inf
    assert np.isfinite(robot.command(P, V2)).all()


def test_raw_estimator_takes_latest_and_checks_robot_index():
    est = RawEstimator(2)
    R = est.update(0.0, [GPSFix(0, 0.0, 1.0, 2.0), CompassReading(1, 0.0, 4.0),
                         OdometryReading(0, 0.0, 1.0, 0.0)])
    assert np.isnan(R[2]) and R[:2].tolist() == [1.0, 2.0] and not est.ready
    R = est.update(0.2, [PoseReading(0, 0.2, 3.0, 4.0, 0.5), GPSFix(1, 0.1, 7.0, 8.0),
                         GPSFix(1, 0.05, 9.0, 9.0)])  # the older fix loses
    assert R.tolist() == [3.0, 4.0, 0.5, 7.0, 8.0, pytest.approx(4.0 - 2 * math.pi)]
    assert est.ready
    R[0] = 99.0  # the caller's copy
    assert est.estimate()[0] == 3.0
    assert est.update(0.3, [GPSFix(np.int64(1), 0.3, 1.0, 1.0)])[3] == 1.0  # numpy index
    for bad in (2, -1, 1.0, "0"):
        with pytest.raises(ValueError, match="measurement robot"):
            est.update(0.4, [GPSFix(bad, 0.4, 0.0, 0.0)])
