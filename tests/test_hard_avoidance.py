"""Avoidance: obstacle geometry, repulsive fields mapped through J, safety filter."""

from __future__ import annotations

import math

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.control.avoidance import (
    Circle,
    Polygon,
    RepulsiveField,
    SafetyFilter,
    clearances,
    obstacle_from_dict,
)

TRI = cs.cluster("triangle3")


def test_signed_distances_and_normals():
    sq = Polygon(((0, 0), (0, 2), (2, 2), (2, 0)))  # clockwise: orientation must not matter
    P = np.array([[1.0, 1.0], [3.0, 1.0], [1.0, -0.5], [1.0, 1.9], [3.0, 3.0]])
    d, n = sq.signed_distance(P)
    np.testing.assert_allclose(d, [-1.0, 1.0, 0.5, -0.1, math.sqrt(2)])
    np.testing.assert_allclose(n[1], [1, 0])
    np.testing.assert_allclose(n[2], [0, -1])
    np.testing.assert_allclose(n[3], [0, 1])  # inside: the way out
    np.testing.assert_allclose(n[4], [math.sqrt(0.5)] * 2)
    c = Circle((1.0, 1.0), 0.5)
    d, n = c.signed_distance(np.array([[3.0, 1.0], [1.0, 1.2]]))
    np.testing.assert_allclose(d, [1.5, -0.3])
    np.testing.assert_allclose(n, [[1, 0], [0, 1]])
    assert isinstance(obstacle_from_dict({"type": "circle", "center": [0, 0], "radius": 1}),
                      Circle)
    with pytest.raises(ValueError, match="radius"):
        Circle((0, 0), -1)
    with pytest.raises(ValueError, match="at least 3"):
        Polygon(((0, 0), (1, 1)))
    with pytest.raises(ValueError, match="obstacle type"):
        obstacle_from_dict({"type": "blob"})


def test_clearances():
    R = np.array([0, 0, 0, 3, 0, 0, 0, 4, 0.0])
    d, h = clearances(R, [Circle((0, -2), 1.0)], robot_radius=0.25)
    assert d == pytest.approx(3.0) and h == pytest.approx(0.75)


def integrate_filter(sf, R, velocity, steps=400, dt=0.1, tau=0.2):
    """Robots with a first-order velocity lag, commanded ``velocity`` through the filter."""
    vel = np.zeros_like(R)
    worst = (math.inf, math.inf)
    for _ in range(steps):
        cmd = sf.apply(R, velocity)
        vel += (cmd - vel) * (dt / (tau + dt))
        R = R + vel * dt
        worst = tuple(min(a, b) for a, b in zip(worst, clearances(R, sf.obstacles,
                                                                  sf.robot_radius), strict=True))
    return R, worst


def test_safety_filter_keeps_the_minimum_distance_head_on():
    sf = SafetyFilter((), min_distance=1.5, gamma=1.0)
    R = np.array([-4, 0.0, 0, 4, 0.01, 0, 0, 8, 0])
    push = np.array([1.0, 0, 0, -1.0, 0, 0, 0, 0, 0])  # straight at each other, 1 m/s
    R, (dmin, _) = integrate_filter(sf, R, push)
    assert dmin >= 1.5 - 1e-3
    assert R[0] > R[3]  # they slid round each other (tangential motion is left alone)


def test_safety_filter_stops_a_robot_at_a_wall():
    wall = Polygon(((2, -5), (3, -5), (3, 5), (2, 5)))
    sf = SafetyFilter((wall,), min_distance=1.0, robot_radius=0.25, margin=0.05, gamma=1.0)
    R = np.array([0, 0, 0, 0, 3, 0, 0, -3, 0.0])
    push = np.array([1.0, 0, 0, 0.5, 0, 0, 0.2, 0, 0])
    R, (_, hmin) = integrate_filter(sf, R, push)
    assert hmin > 0.0  # footprint never touched the wall
    assert R[0] > 1.5  # it did get close


def field_term(R, **kw):
    f = RepulsiveField((Circle((3.0, -3.0), 0.5),), **kw)
    term = f.cluster_term(TRI)

    class Ctx:
        C_hat = TRI.forward(R)
        R_hat = R

    return f, term(Ctx), Ctx


def test_cluster_term_keeps_shape_with_room_and_deforms_when_it_must():
    shape = np.array([k == "shape" for k in TRI.kinds])
    base = TRI.inverse(np.array([0, 0, 0, 0, 0, 0, 4, 4, math.radians(60)]))
    # robot 3 at (-1.15, -2): put the post 1.2 m from its footprint (room), then 0.06 m
    for gap, expect_rigid in ((1.2, True), (0.1, False)):
        R = base.copy()
        post = R[6:8] + np.array([0.0, -(0.5 + 0.25 + gap)])
        f = RepulsiveField((Circle(tuple(post), 0.5),), robot_radius=0.25, influence=1.5,
                           gain=0.05)
        v, room = f.robot_velocity(R)
        assert v[7] > 0 and not v[:6].any()  # only robot 3 is pushed, away from the post

        class Ctx:
            C_hat = TRI.forward(R)
            R_hat = R

        u = f.cluster_term(TRI)(Ctx)
        full = TRI.jacobian(R) @ v  # what the robots would need exactly
        ratio = np.abs(u[shape]).sum() / np.abs(full[shape]).sum()
        achieved = TRI.inverse_jacobian(Ctx.C_hat) @ u
        if expect_rigid:
            assert room > 0.5 and ratio < 0.3
            assert u[1] > 0.2 * v[7]  # the whole cluster moves away instead (yc)
            assert achieved[1] > 0  # robot 1 moves with it
        else:
            assert room < 0.05 and ratio > 0.9
            np.testing.assert_allclose(achieved[6:8], v[6:8], atol=0.1 * v[7])


def test_field_validation():
    with pytest.raises(ValueError, match="pair_influence"):
        RepulsiveField((), min_distance=2.0, pair_influence=1.0)


def squeeze(**avoidance):
    """The operator asks for a triangle whose robots 2 and 3 would be 0.35 m apart."""
    import tomllib
    from importlib import resources

    from clusterspace.scenario.schema import parse_scenario
    from clusterspace.sim.runner import simulate

    text = resources.files("clusterspace.scenario").joinpath("scenarios/narrow-passage.toml")
    data = tomllib.loads(text.read_text())
    data.pop("templates")
    data.update(obstacles=[], duration=40.0, scoring={"start": 0.0},
                desired={"type": "regulation",
                         "values": {"xc": 0.0, "p": 1.0, "q": 1.0, "beta": 20.0}})
    data["avoidance"] = dict(data["avoidance"], **avoidance)
    _, metrics, _ = simulate(parse_scenario(data, "squeeze"))
    return metrics["safety"]["min_robot_distance_m"]


def test_minimum_distance_holds_when_the_operator_asks_for_less():
    assert squeeze() >= 1.5  # field and filter (the narrow-passage settings)
    assert squeeze(gain=0.0) >= 1.5  # the filter alone (its 0.1 m buffer absorbs lag, noise)
    assert squeeze(gain=0.0, safety_filter=False) < 1.0  # neither: the robots close in
