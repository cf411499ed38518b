"""Template switching: line3, motions, bumpless transfer, the narrow passage."""

from __future__ import annotations

import math
import tomllib
from importlib import resources

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.control import ClusterController, CommandLimits, Gains
from clusterspace.control.templates import (
    Phase,
    Reexpressed,
    SmoothMoves,
    TemplateSwitcher,
)

TRI = cs.cluster("triangle3")
KT = {v: 0.5 for v in TRI.cluster_vars}


def test_line3_is_exact_and_regular_on_a_straight_line():
    cl = cs.cluster("line3")
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = rng.uniform(-5, 5, 9)
        R[2::3] = cs.wrap_angle(R[2::3])
        C = cl.forward(R)
        np.testing.assert_allclose(cl.inverse(C), R, atol=1e-9)
        np.testing.assert_allclose(cl.jacobian(R) @ cl.inverse_jacobian(C), np.eye(9),
                                   atol=1e-8)
    line = np.array([3, 0, 0, 0, 0, 0, -3, 0, 0.0])  # robot 2 in the middle
    assert cl.condition(cl.forward(line)) < 50
    assert TRI.condition(TRI.forward(line[[3, 4, 5, 0, 1, 2, 6, 7, 8]])) > 1e6
    assert cl.condition(np.array([0, 0, 0, 0, 0, 0, 0.0, 1.0, 0.5])) > 1e12  # L = 0


def test_smooth_moves_and_reexpressed():
    C0 = np.array([0, 0, math.radians(170), 0, 0, 0, 4, 4, 1.0])
    m = SmoothMoves(TRI, C0, [(10.0, {"xc": 5.0, "thc": math.radians(-170)}),
                              (5.0, {"p": 6.0})], t0=2.0)
    assert m.end_time == 17.0
    np.testing.assert_allclose(m(0.0)[0], C0)
    end, dend = m(30.0)
    assert end[0] == 5.0 and end[6] == 6.0 and not dend.any()
    assert end[2] == pytest.approx(math.radians(-170))
    mid = m(7.0)[0]
    assert abs(mid[2]) == pytest.approx(math.pi, abs=1e-9)  # the short way round, via pi
    for t in (3.0, 7.5, 13.0):
        h = 1e-5
        fd = (m(t + h)[0] - m(t - h)[0]) / (2 * h)
        fd[TRI.angle_mask] = cs.wrap_angle(fd[TRI.angle_mask] * 2 * h) / (2 * h)
        np.testing.assert_allclose(m(t)[1], fd, atol=1e-6)
    with pytest.raises(ValueError, match="duration"):
        SmoothMoves(TRI, C0, [(0.0, {"xc": 1.0})])
    re = Reexpressed(m, TRI, cs.cluster("line3"))
    C, dC = re(7.5)
    R = TRI.inverse(m(7.5)[0])
    np.testing.assert_allclose(C, cs.cluster("line3").forward(R))
    exact = cs.cluster("line3").cluster_velocity(R, TRI.robot_velocity(m(7.5)[0], m(7.5)[1]))
    np.testing.assert_allclose(dC, exact, atol=1e-5)


def test_template_names_come_from_the_one_cluster_registry():
    assert cs.cluster("line3") is cs.cluster("line3")
    assert cs.cluster("triangle3").name == "triangle3"
    assert cs.cluster("triangle3[312]").perm == (3, 1, 2)
    assert cs.cluster("planar[21]", n=2).perm == (2, 1)
    for bad, why in (("hexagon", "unknown cluster"), ("planar", "parameter n"),
                     ("triangle3[ab]", "robot numbers"), ("triangle3[112]", "permutation")):
        with pytest.raises(ValueError, match=why):
            cs.cluster(bad)


def switch_run(blend_time, accel, steps=200, dt=0.1):
    """Noise-free triangle -> line switch at t = 5 s, the line moving from the start pose."""
    lin = cs.cluster("line3")
    lim = CommandLimits(robot_speed=1.0)
    kl = {v: 0.5 for v in lin.cluster_vars}

    def line_motion(start, t0):
        return SmoothMoves(lin, start, [(8.0, {"b": 0.0, "a": 0.0, "L": 6.0, "thc": 0.0})], t0)

    sw = TemplateSwitcher(
        TRI,
        [Phase("tri", ClusterController(TRI, gains=Gains(kp=KT), limits=lim)),
         Phase("line", ClusterController(lin, gains=Gains(kp={"xc": 0.5, "yc": 0.5, **kl}),
                                         limits=lim, inverse="dls"), line_motion)],
        schedule=[(5.0, "line")], blend_time=blend_time, accel_limit=accel)
    C0 = np.array([0, 0, 0, 0, 0, 0, 4, 4, math.radians(60)])
    # the triangle phase is chasing a moving goal, so the command is not zero at the switch
    tri_goal = SmoothMoves(TRI, C0, [(10.0, {"xc": 3.0, "beta": math.radians(80)})])
    R = TRI.inverse(C0)
    st = sw.initial_state()
    prev = np.zeros(9)
    rates = []
    for k in range(steps):
        Cd, dCd = tri_goal(k * dt)
        dR, st, info = sw.step(st, TRI.forward(R), Cd, dCd, dt)
        rates.append(np.hypot(*(dR - prev).reshape(3, 3)[:, :2].T).max() / dt)
        prev = dR
        R = R + dR * dt
    return np.array(rates), R, st, info


def test_template_switch_respects_the_acceleration_limit():
    accel = 0.5
    rates, R, st, info = switch_run(blend_time=2.0, accel=accel)
    assert [e[1:] for e in st.log] == [("tri", "line")]
    assert info.template == "line" and rates.max() <= accel + 1e-9
    # the switch did its job: a straight, evenly spaced line of length 6
    lin = cs.cluster("line3")
    C = lin.forward(R)
    assert abs(C[lin.index("b")]) < 0.05 and abs(C[lin.index("L")] - 6) < 0.05
    # without the bumpless transfer the command jumps at the switch ...
    naive, _, _, _ = switch_run(blend_time=0.0, accel=None)
    k = 50  # the tick of the switch
    assert naive[k] > 4 * accel
    # ... and the cross-fade alone (no slew limit) already removes most of the jump
    faded, _, _, _ = switch_run(blend_time=2.0, accel=None)
    assert faded[k:k + 25].max() < 0.5 * naive[k]


def test_switcher_request_and_reset_keep_the_phase():
    lin = cs.cluster("line3")
    sw = TemplateSwitcher(TRI, [Phase("tri", ClusterController(TRI, gains=Gains(kp=KT))),
                                Phase("line", ClusterController(lin, gains=Gains(
                                    kp={"xc": 0.5})))], blend_time=0.0, accel_limit=None)
    C = np.array([0, 0, 0, 0, 0, 0, 4, 4, 1.0])
    st = sw.initial_state()
    _, st, info = sw.step(st, C, C, None, 0.1)
    assert info.template == "tri"
    sw.request("line")
    _, st, info = sw.step(st, C, C, None, 0.1)
    assert info.template == "line"
    st2 = sw.initial_state()  # what a session does after a hold
    assert sw.phases[st2.active].name == "line" and st2.t == pytest.approx(0.2)
    dR, _, info = sw.step(st2, np.full(9, np.nan), C, None, 0.1)
    assert not dR.any() and info.reason == "no input"
    with pytest.raises(ValueError, match="unknown name"):
        sw.request("circle")
    with pytest.raises(ValueError, match="motion=None"):
        TemplateSwitcher(TRI, [Phase("tri", sw.phases[0].controller, lambda s, t: None)])


# ---------------------------------------------------------------------------- the scenario
@pytest.fixture(scope="module")
def passage():
    from clusterspace.sim.runner import simulate

    rec, metrics, session = simulate("narrow-passage")
    return rec, metrics, session


def test_narrow_passage_scenario(passage):
    rec, metrics, session = passage
    sc = session.scenario
    s = metrics["safety"]
    # no robot inside an obstacle (footprint included), no pair closer than the minimum
    assert s["min_obstacle_clearance_m"] > 0.0
    assert s["min_robot_distance_m"] >= sc.avoidance.min_distance
    # at the template switches no command changes faster than the acceleration limit
    assert s["max_command_accel_mps2"] <= sc.templates.accel_limit + 1e-9
    assert [e[2] for e in session.controller._last.log] == ["line", "triangle"]
    # the triangle is wider than the passage, and every robot went through it
    R = np.asarray(rec.R_true)
    P = R.reshape(len(R), 3, 3)[:, :, :2]
    C0 = TRI.forward(R[0])
    width0 = np.ptp(P[0, :, 1])
    assert width0 > 2.0 + 2 * sc.avoidance.robot_radius
    for i in range(3):
        inside = (P[:, i, 0] > 10) & (P[:, i, 0] < 20)
        assert inside.any() and np.all(np.abs(P[inside, i, 1]) < 0.75)
    assert (P[-1, :, 0] > 21).all()
    # and it is a triangle again at the end, like the one it started as
    C = TRI.forward(R[-1])
    np.testing.assert_allclose(C[6:], C0[6:], atol=0.1)
    assert not any(rec.held[3:])  # only before the first fixes arrived


def test_avoidance_is_what_keeps_robot_3_off_the_post():
    from clusterspace.scenario.schema import parse_scenario
    from clusterspace.sim.runner import simulate

    text = resources.files("clusterspace.scenario").joinpath("scenarios/narrow-passage.toml")
    data = tomllib.loads(text.read_text())
    data.update(duration=12.0, templates=None)
    data["scoring"] = {"start": 0.0}
    data["avoidance"] = dict(data["avoidance"], gain=0.0, safety_filter=False)
    data = {k: v for k, v in data.items() if v is not None}
    _, metrics, _ = simulate(parse_scenario(data, "no-avoidance"))
    assert metrics["safety"]["min_obstacle_clearance_m"] < 0.0


def test_scenario_sections_are_validated():
    from clusterspace.scenario.schema import ScenarioError, parse_scenario

    text = resources.files("clusterspace.scenario").joinpath("scenarios/narrow-passage.toml")
    data = tomllib.loads(text.read_text())
    bad = dict(data, templates=dict(data["templates"], switch=[
        dict(data["templates"]["switch"][0], kp={"zz": 1.0})]))
    with pytest.raises(ScenarioError, match=r"switch.0.kp.zz"):
        parse_scenario(bad, "bad")
    bad = dict(data, obstacles=[{"type": "circle", "center": [0, 0], "radius": -1}])
    with pytest.raises(ScenarioError, match="radius"):
        parse_scenario(bad, "bad")
    bad = dict(data, avoidance=dict(data["avoidance"], pair_influence=1.0))
    with pytest.raises(ScenarioError, match="pair_influence"):
        parse_scenario(bad, "bad")


def line_up(update=None):
    from clusterspace.scenario.schema import load_scenario
    from clusterspace.sim.runner import simulate

    sc = load_scenario("line-up")
    if update:
        sc = sc.model_copy(update=update(sc))
    rec, metrics, session = simulate(sc)
    R = np.asarray(rec.R_true)
    P = R.reshape(len(R), 3, 3)[:, :, :2]
    offset = np.hypot(*(P[:, 0] - (P[:, 1] + P[:, 2]) / 2).T)  # robot 1 from the middle
    hold = (rec.t > 35) & (rec.t < 60)
    return rec, metrics, session, offset[hold].mean()


def test_line_up_scenario_uses_the_equivalent_geometry():
    rec, metrics, session, off = line_up()
    log = session.controller._last.log
    assert [(round(t), a, b) for t, a, b in log] == [(10, "start", "equivalent"),
                                                     (60, "equivalent", "start")]
    assert metrics["safety"]["max_command_accel_mps2"] <= 1.0 + 1e-9
    assert np.isfinite(rec.dR_cmd).all()
    assert off < 0.2  # the line, robot 1 in the middle, held against 0.3 m CEP GPS
    # the same operator command in the singular labelling (robust inverse, no relabelling)
    _, _, _, off_plain = line_up(lambda sc: {"templates": sc.templates.model_copy(
        update={"equivalent_geometry": None})})
    assert off < 0.5 * off_plain
    # back to the right triangle at the end
    C = TRI.forward(np.asarray(rec.R_true)[-1])
    assert abs(C[8] - math.pi / 2) < math.radians(5)


def test_shape_policy_in_a_scenario_keeps_beta_off_the_singular_line():
    from clusterspace.scenario.sections import ShapePolicyConfig

    def update(sc):
        return {"templates": None,
                "shape_policy": ShapePolicyConfig(limits={"beta": (-160.0, 160.0)})}

    rec, _, _, _ = line_up(update)
    beta = np.degrees(np.asarray(rec.C_true)[:, 8])
    hold = (rec.t > 35) & (rec.t < 60)
    assert np.abs(beta[hold] - 160).mean() < 2.0  # held at the limit, not at 180
    assert np.abs(beta).max() < 168.0  # never near the singular line (GPS noise included)
    assert np.degrees(np.asarray(rec.C_des)[:, 8]).max() == pytest.approx(180.0)


def test_pilot_station_sees_the_scenario_sections():
    from clusterspace.pilot.live import live_session
    from clusterspace.sim import build_session

    live = live_session(build_session("narrow-passage"))
    try:
        kinds = sorted(o["type"] for o in live.obstacles)
        assert kinds == ["circle", "polygon", "polygon"]
        assert live.controlled == TRI.cluster_vars  # every variable, holonomic robots
    finally:
        live.close()
