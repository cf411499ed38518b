"""Singularities: robust inverse, near-singular runs, shape policy, relabelling."""

from __future__ import annotations

import math

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.control import ClusterController, CommandLimits, Gains
from clusterspace.control.singularity import (
    DampedLeastSquares,
    DampingSchedule,
    RelabelledCluster,
    ShapePolicy,
    equivalent_line_geometry,
    triangle3_policy,
)
from clusterspace.control.templates import Phase, TemplateSwitcher, equivalent_geometry_rule

TRI = cs.cluster("triangle3")
KP = {"xc": 0.5, "yc": 0.5, "thc": 0.4, "p": 0.5, "q": 0.5, "beta": 0.5}


def tri(beta_deg, p=10.0, q=10.0, xc=0.0, thc=0.0):
    return np.array([xc, 0, thc, 0, 0, 0, p, q, math.radians(beta_deg)])


def test_dls_is_exact_away_from_singularities():
    C = tri(90)
    M, kappa = DampedLeastSquares().evaluate(TRI, C)
    np.testing.assert_allclose(M, TRI.inverse_jacobian(C), atol=1e-12)
    assert kappa == pytest.approx(TRI.condition(C))


def test_dls_gain_is_bounded_and_schedule_smooth():
    sched = DampingSchedule(threshold=0.03, max_damping=0.05)
    lam = [sched.damping(s) for s in np.linspace(0, 0.05, 501)]
    assert lam[0] == pytest.approx(0.05) and lam[-1] == 0.0
    assert np.all(np.diff(lam) <= 1e-15)  # damping only grows as sigma_min falls
    assert max(abs(np.diff(lam))) < 0.01  # no jump
    dls = DampedLeastSquares(sched)
    for b in (170, 179, 179.9, 179.999):
        M, kappa = dls.evaluate(TRI, tri(b))
        exact_norm = np.linalg.norm(TRI.inverse_jacobian(tri(b)), 2)
        assert np.linalg.norm(M, 2) <= 1 / (2 * 0.05) + 1e-9 < exact_norm or b == 170
        assert kappa == pytest.approx(TRI.condition(tri(b)), rel=1e-6)  # the monitor is honest
    M, _ = dls.evaluate(TRI, tri(180))  # exactly singular: no matrix, or a finite one
    assert M is None or np.isfinite(M).all()


def closed_loop(inverse, bend, T=60.0, dt=0.1, noise=0.0, seed=0):
    """Ideal holonomic robots; beta ramps from 150 deg to ``bend`` in 20 s while xc moves."""
    rng = np.random.default_rng(seed)
    ctrl = ClusterController(TRI, gains=Gains(kp=KP), limits=CommandLimits(robot_speed=1.0),
                             inverse=inverse)
    R = TRI.inverse(tri(150))
    st = ctrl.initial_state()
    err, speed, finite, conds = [], [], True, []
    for k in range(int(T / dt)):
        t = k * dt
        s = min(t / 20, 1.0)
        Cd = tri(150 + (bend - 150) * s, xc=0.2 * t)
        dCd = np.zeros(9)
        dCd[0], dCd[8] = 0.2, (math.radians(bend - 150) / 20 if t < 20 else 0.0)
        Rm = R.copy()
        Rm[0::3] += noise * rng.standard_normal(3)
        Rm[1::3] += noise * rng.standard_normal(3)
        dR, st, info = ctrl.step(st, TRI.forward(Rm), Cd, dCd, dt)
        finite &= bool(np.isfinite(dR).all())
        speed.append(np.hypot(dR[0::3], dR[1::3]).max())
        conds.append(info.condition)
        R = R + dR * dt
        D = TRI.inverse(Cd) - R  # robot-space error: free of the labelling and of thc's blow-up
        err.append(np.hypot(D[0::3], D[1::3]).max())
    return np.array(err), np.array(speed), finite, np.array(conds)


@pytest.mark.parametrize("inverse", ["exact", "dls"])
@pytest.mark.parametrize("bend", [179.0, 179.9, 180.0])
def test_near_singular_runs_bounded_and_finite(inverse, bend):
    _err, speed, finite, conds = closed_loop(inverse, bend, T=30.0, noise=0.3)
    assert finite
    assert speed.max() <= 1.0 + 1e-9
    assert conds.max() > 1e3  # it really went near the singular set


def test_robust_inverse_keeps_tracking_bounded_where_plain_does_not():
    e_exact, _, _, _ = closed_loop("exact", 179.9)
    e_dls, _, _, _ = closed_loop("dls", 179.9)
    # plain inverse + condition guard: the command fades, the cluster stalls, error grows
    assert e_exact[-1] > 4.0 and e_exact[-1] > e_exact[300] + 1.5
    # robust inverse: tracks to within a few cm all the way
    assert e_dls.max() < 0.1
    # and with the paper-like measurement noise on every robot
    n_exact, _, _, _ = closed_loop("exact", 179.9, noise=0.3)
    n_dls, _, _, _ = closed_loop("dls", 179.9, noise=0.3)
    assert n_dls.max() < 1.0 < n_exact[-100:].mean()


def test_shape_policy_clamps_and_completes():
    pol = triangle3_policy(min_side=1.5, max_beta_deg=160)
    C, dC, active = pol.apply(TRI, tri(175, p=0.5), np.ones(9))
    assert active and C[6] == 1.5 and C[8] == pytest.approx(math.radians(160))
    assert dC[6] == 0 and dC[8] == 0 and dC[0] == 1
    C, _, _ = pol.apply(TRI, tri(-179), None)  # nearer end on the circle
    assert C[8] == pytest.approx(-math.radians(160))
    C, _, _ = pol.apply(TRI, tri(180), None)  # equidistant: keeps the sign of +pi
    assert C[8] == pytest.approx(math.radians(160))
    _, _, active = pol.apply(TRI, tri(90))
    assert not active
    skew = cs.cluster("triangle3_skew")
    pol = ShapePolicy(limits={"beta": (0.2, 2.8)}, defaults={"xi": 0.0, "beta": 1.0})
    C = pol.complete(skew, {"d": 4.0, "xc": 2.0}, base=np.full(9, 0.3))
    assert C[skew.index("xi")] == 0.0 and C[skew.index("d")] == 4.0 and C[0] == 2.0
    assert C[skew.index("beta")] == 1.0 and C[skew.index("phi1")] == 0.3
    with pytest.raises(ValueError, match="lo < hi"):
        ShapePolicy(limits={"p": (3.0, 1.0)})
    with pytest.raises(ValueError, match="unknown cluster variable"):
        ShapePolicy(limits={"zz": (0.0, 1.0)}).apply(TRI, tri(90))


def test_barrier_term_pushes_back_inside():
    pol = triangle3_policy(max_beta_deg=160)
    term = pol.barrier_term(TRI)

    class Ctx:
        C_hat = tri(170)

    u = term(Ctx)
    assert u[8] < 0 and np.count_nonzero(u) == 1
    Ctx.C_hat = tri(120)
    assert not term(Ctx).any()


def test_relabelled_cluster_is_consistent():
    eq = RelabelledCluster(TRI, (2, 1, 3))
    rng = np.random.default_rng(1)
    R = rng.uniform(-5, 5, 9)
    R[2::3] = cs.wrap_angle(R[2::3])
    C = eq.forward(R)
    np.testing.assert_allclose(eq.inverse(C), R, atol=1e-9)
    np.testing.assert_allclose(eq.jacobian(R) @ eq.inverse_jacobian(C), np.eye(9), atol=1e-8)
    swapped = R.reshape(3, 3)[[1, 0, 2]].reshape(-1)
    np.testing.assert_allclose(C, TRI.forward(swapped))
    with pytest.raises(ValueError, match="permutation"):
        RelabelledCluster(TRI, (1, 1, 3))


def line_run(controller, noise=0.0, seed=0, steps=600, dt=0.1):
    """Operator drives triangle3 to the line with robot 1 in the middle (p = q, beta -> pi)."""
    rng = np.random.default_rng(seed)
    R = TRI.inverse(tri(120, p=8, q=8))
    st = controller.initial_state()
    prev = np.zeros(9)
    rates, err = [], []
    for k in range(steps):
        t = k * dt
        Cd = tri(120 + 60 * min(t / 25, 1.0), p=8, q=8)
        dCd = np.zeros(9)
        dCd[8] = math.radians(60 / 25) if t < 25 else 0.0
        Rm = R.copy()
        Rm[0::3] += noise * rng.standard_normal(3)
        Rm[1::3] += noise * rng.standard_normal(3)
        dR, st, _info = controller.step(st, TRI.forward(Rm), Cd, dCd, dt)
        assert np.isfinite(dR).all()
        rates.append(np.hypot(*(dR - prev).reshape(3, 3)[:, :2].T).max() / dt)
        prev = dR
        R = R + dR * dt
        D = TRI.inverse(Cd) - R
        err.append(np.hypot(D[0::3], D[1::3]).max())
    return R, st, np.array(rates), np.array(err)


def switcher(accel):
    eq = equivalent_line_geometry(TRI, middle=1)
    lim = CommandLimits(robot_speed=1.0)
    phases = [Phase("triangle", ClusterController(TRI, gains=Gains(kp=KP), limits=lim)),
              Phase("relabelled", ClusterController(eq, gains=Gains(kp=KP), limits=lim))]
    rule = equivalent_geometry_rule(TRI, "triangle", "relabelled")
    return TemplateSwitcher(TRI, phases, rule=rule, blend_time=2.0, accel_limit=accel)


def test_equivalent_geometry_reaches_the_line_without_a_command_jump():
    accel = 0.5
    R, st, rates, err = line_run(switcher(accel))
    assert [s[2] for s in st.log] == ["relabelled"]  # switched once, never chattered back
    assert 10 < st.log[0][0] < 25  # on the way, before the line is reached
    assert rates[1:].max() <= accel + 1e-9
    assert err[-1] < 0.02  # the line is reached: robot 1 exactly in the middle
    P = R.reshape(3, 3)[:, :2]
    assert np.hypot(*(P[0] - (P[1] + P[2]) / 2)) < 0.02


def test_equivalent_geometry_beats_the_singular_labelling_under_noise():
    lim = CommandLimits(robot_speed=1.0)
    plain = ClusterController(TRI, gains=Gains(kp=KP), limits=lim)
    _, _, _, e_plain = line_run(plain, noise=0.1)
    _, _, _, e_eq = line_run(switcher(0.5), noise=0.1)
    # holding the line: with robot 1 in the middle the measurement noise is amplified
    # (thc from a tiny r1 - c); relabelled, the same line is a well-conditioned shape
    assert e_eq[-200:].mean() < 0.5 * e_plain[-200:].mean()


@pytest.mark.parametrize("inverse", ["exact", "dls"])
def test_near_singular_scenario_runs_stay_bounded(inverse):
    """paper-fig7's robots, sensors and limits, told to flatten into the singular line."""
    from clusterspace.scenario.schema import RegulationConfig, load_scenario
    from clusterspace.sim.runner import simulate

    sc = load_scenario("paper-fig7")
    desired = RegulationConfig(type="regulation", values={"p": 10.0, "q": 10.0, "beta": 90.0},
                               steps=[{"t": 5.0, "values": {"beta": 179.9}},
                                      {"t": 25.0, "values": {"beta": 180.0}}])
    sc = sc.model_copy(update={"duration": 40.0, "desired": desired, "controller":
                               sc.controller.model_copy(update={"inverse": inverse})})
    rec, _, _ = simulate(sc)
    live = ~np.asarray(rec.held)
    dR = np.asarray(rec.dR_cmd)
    assert np.isfinite(dR).all() and np.isfinite(np.asarray(rec.commands)).all()
    assert np.hypot(dR[:, 0::3], dR[:, 1::3]).max() <= sc.controller.limits.robot_speed + 1e-9
    # the monitor: a condition number on every live tick, and it saw the singular set
    cond = np.asarray(rec.condition)[live]
    assert not np.isnan(cond).any() and cond.max() > 1e3
