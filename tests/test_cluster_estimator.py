"""The cluster-space estimator: one EKF of the cluster vector, fed by every robot's fixes.

Exact without noise, following the commands between fixes, holding a formation's shape
better than a per-robot filter can (its own process noise per kind of variable), healthy and
faulty as the loop needs, and selectable in scenarios.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.loop import CommandedEstimator, check_parts
from clusterspace.models import ClusterEstimator, FusedEstimator
from clusterspace.models.sensors import GPS, Compass, CompassReading, GPSFix, OdometryReading
from clusterspace.scenario.build import initial_poses, make_cluster, make_estimator, placed_poses
from clusterspace.scenario.schema import Scenario, load_scenario
from clusterspace.sim.runner import simulate

TRIANGLE = cs.cluster("triangle3")
C0 = TRIANGLE.vector({"xc": 1.0, "yc": -2.0, "thc": 0.3, "phi1": 0.1, "phi2": -0.2,
                      "phi3": 0.5, "p": 10.0, "q": 8.0, "beta": 1.2})


def fixes(R: np.ndarray, t: float) -> list:
    """Noise-free GPS fixes and compass readings of every robot at ``R``."""
    P = R.reshape(-1, 3)
    return ([GPSFix(i, t, float(x), float(y)) for i, (x, y, _) in enumerate(P)]
            + [CompassReading(i, t, float(th)) for i, (_, _, th) in enumerate(P)])


def test_without_noise_the_estimate_is_the_truth_and_waits_for_every_robot():
    est = ClusterEstimator(TRIANGLE)
    R = TRIANGLE.inverse(C0)
    partial = est.update(0.0, [f for f in fixes(R, 0.0) if f.robot < 2])
    assert not est.ready and np.isnan(partial[6:]).all()
    assert est.fault(0.0) == "robot 3: no position fix yet"
    for k in range(5):
        out = est.update(0.1 * k, fixes(R, 0.1 * k))
    assert est.ready and est.fault(0.4) is None
    np.testing.assert_allclose(out, R, atol=1e-9)


def test_between_fixes_it_follows_the_commanded_velocities():
    est = ClusterEstimator(cs.cluster("line2"))
    R = np.array([2.0, 0.0, math.pi / 2, -2.0, 0.0, math.pi / 2])  # both facing north
    est.update(0.0, fixes(R, 0.0))
    est.command(0.0, np.array([[0.5, 0.0], [0.5, 0.0]]))  # (v, omega): 0.5 m/s ahead
    out = est.update(2.0, [])
    np.testing.assert_allclose(out, R + np.array([0, 1.0, 0, 0, 1.0, 0]), atol=1e-9)
    # a fix older than two seconds makes it unfit, naming the robot
    assert est.fault(2.0) == "robot 1: no position fix for 2 s, over the 1 s position timeout"


def shape_errors(est, seed: int, seconds: float = 120.0) -> np.ndarray:
    """Estimated minus true (p, q, beta) of a still triangle under the paper's GPS and
    compass, from 30 s on (after the filter has settled)."""
    rng = np.random.default_rng(seed)
    gps, compass = GPS(cep_m=0.95), Compass()
    R = TRIANGLE.inverse(C0)
    P = R.reshape(3, 3)
    errs = []
    for k in range(int(seconds * 10)):
        t = 0.1 * k
        meas = gps.poll(t, P, None, rng) + compass.poll(t, P, None, rng)
        est.command(t, np.zeros((3, 2)))
        R_hat = est.update(t, meas)
        if t >= 30.0:
            errs.append(TRIANGLE.forward(R_hat)[6:] - C0[6:])
    return np.array(errs)


def test_a_held_formation_keeps_its_shape_better_than_per_robot_filters_do():
    cluster_mse = np.mean([(shape_errors(ClusterEstimator(TRIANGLE), s) ** 2).mean(axis=0)
                           for s in range(3)], axis=0)
    fused_mse = np.mean([(shape_errors(FusedEstimator(3), s) ** 2).mean(axis=0)
                         for s in range(3)], axis=0)
    # the shape's small process noise averages it over many more fixes
    assert (cluster_mse < 0.5 * fused_mse).all(), (cluster_mse, fused_mse)
    loose = ClusterEstimator(TRIANGLE, q_shape=2e-3)  # the shape as free as the position
    loose_mse = (shape_errors(loose, 0) ** 2).mean(axis=0)
    assert (cluster_mse < loose_mse).all()


def test_it_is_a_commanded_estimator_of_the_loop():
    est = ClusterEstimator(TRIANGLE)
    check_parts(estimator=est)
    assert isinstance(est, CommandedEstimator)


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"gps_sigma": 0.0}, "gps_sigma"),
    ({"q_shape": -1.0}, "q_shape"),
    ({"q_position": math.inf}, "q_position"),
    ({"position_timeout": -1.0}, "position_timeout"),
])
def test_bad_parameters_are_refused_naming_them(kwargs, names):
    with pytest.raises(ValueError, match=names):
        ClusterEstimator(TRIANGLE, **kwargs)


def test_a_non_finite_fix_is_dropped_not_fused():
    est = ClusterEstimator(TRIANGLE)
    R = TRIANGLE.inverse(C0)
    est.update(0.0, fixes(R, 0.0))
    est.update(0.1, [GPSFix(0, 0.1, math.nan, 0.0), CompassReading(1, 0.1, math.inf)])
    assert est.age(0.1)[:2] == pytest.approx([0.1, 0.1])  # neither refreshed a robot
    np.testing.assert_allclose(est.update(0.2, fixes(R, 0.2)), R, atol=1e-9)
    assert est.fault(0.2) is None


def test_bad_inputs_are_refused_naming_them():
    est = ClusterEstimator(TRIANGLE)
    with pytest.raises(ValueError, match=r"measurement robot: expected an index in \[0, 3\)"):
        est.update(0.0, [GPSFix(5, 0.0, 1.0, 1.0)])
    with pytest.raises(ValueError, match=r"body_velocity: expected shape \(3, 3\) or \(3, 2\)"):
        est.command(0.0, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="cluster: expected a Cluster"):
        ClusterEstimator("triangle3")


def test_scenarios_select_it_and_check_its_params():
    d = load_scenario("paper-fig7-tuned").model_dump(mode="json")
    d["duration"] = 20.0
    d["estimator"] = {"type": "cluster", "params": {"q_shape": 1e-6}}
    sc = Scenario.model_validate(d)
    est = make_estimator(sc, 3, cs.cluster("triangle3"))
    assert isinstance(est, ClusterEstimator) and est.q["shape"] == 1e-6
    _, metrics, session = simulate(sc)
    assert isinstance(session.estimator, ClusterEstimator)
    assert metrics["estimator"] == "cluster"
    assert all(math.isfinite(v["mse_true"]) for v in metrics["variables"].values())
    d["estimator"]["params"] = {"q_shape": 1e-6, "gps_sigma": 0.5}  # the filter's own noise
    assert make_estimator(Scenario.model_validate(d), 3, cs.cluster("triangle3")).gps_var == 0.25
    d["estimator"]["params"] = {"formation": 1.0}
    with pytest.raises(ValueError, match=r"params: unknown \['formation'\]"):
        Scenario.model_validate(d)
    d["estimator"]["params"] = {"q_xy": 1e-3}  # a fused-estimator parameter
    with pytest.raises(ValueError, match=r"params: unknown \['q_xy'\]"):
        Scenario.model_validate(d)
    d["estimator"] = {"type": "raw", "params": {"q_shape": 1e-6}}
    with pytest.raises(ValueError, match="params: the 'raw' estimator takes none"):
        Scenario.model_validate(d)


def test_the_commanded_formation_is_a_prior_on_the_shape():
    # robots placed in formation: the first fixes (0.8 m noise) barely move a shape known to
    # 0.05 m, in the given cluster's angle convention (compass here)
    compass = TRIANGLE.with_convention("compass")
    formation = compass.forward(TRIANGLE.inverse(C0))  # the same formation, compass angles
    rng = np.random.default_rng(11)
    R = TRIANGLE.inverse(C0)
    noisy = R + np.tile([0.8, 0.8, 0.0], 3) * rng.standard_normal(9)
    with_prior = ClusterEstimator(compass, formation=formation, formation_sigma_m=0.05,
                                  formation_sigma_rad=0.01)
    without = ClusterEstimator(compass)
    shape = slice(6, 9)
    for est in (with_prior, without):
        est.update(0.0, fixes(noisy, 0.0))
    err_prior = TRIANGLE.forward(with_prior.estimate())[shape] - C0[shape]
    err_none = TRIANGLE.forward(without.estimate())[shape] - C0[shape]
    assert np.abs(err_prior[:2]).max() < 0.15 and abs(err_prior[2]) < 0.03
    assert np.abs(err_none).max() > 3 * np.abs(err_prior).max()
    with pytest.raises(ValueError, match="formation: expected a cluster vector of shape"):
        ClusterEstimator(TRIANGLE, formation=np.zeros(4))


def test_scenarios_give_the_placed_start_as_the_formation_prior():
    d = load_scenario("paper-fig7-tuned").model_dump(mode="json")
    d["duration"] = 10.0
    d["estimator"] = {"type": "cluster", "formation_prior": True,
                      "params": {"formation_sigma_m": 0.2}}
    _, metrics, session = simulate(Scenario.model_validate(d))
    est = session.estimator
    assert est.formation is not None
    np.testing.assert_allclose(est.formation[6:8], [10.0, 10.0])  # p, q of the desired start
    C0_enu = session.cluster.forward(initial_poses(Scenario.model_validate(d), session.cluster))
    np.testing.assert_allclose(est.formation[6:], C0_enu[6:])  # the placed start, ENU
    assert all(math.isfinite(v["mse_true"]) for v in metrics["variables"].values())
    d["estimator"] = {"type": "fused", "formation_prior": True}
    with pytest.raises(ValueError, match="formation_prior: only the 'cluster' estimator"):
        Scenario.model_validate(d)


def test_its_covariance_follows_odometry_driving_like_a_monte_carlo_of_the_robots():
    """Two robots drive and turn on noisy odometry for 4 s from an uncertain start (5 deg
    headings): the filter's covariance of the cluster vector matches the spread of 4000
    sampled robot pairs driven by the same readings, heading error turning into position
    and shape drift included."""
    line = cs.cluster("line2")
    sig_v, sig_w, dt, steps = 0.05, math.radians(2.0), 0.1, 40
    est = ClusterEstimator(line, gps_sigma=0.05, compass_sigma=math.radians(5.0),
                           q_position=0.0, q_orientation=0.0, q_relative=0.0, q_shape=0.0,
                           odometry_sigma_v=sig_v, odometry_sigma_omega=sig_w)
    R0 = np.array([3.0, 0.0, 1.2, -3.0, 0.0, 0.4])
    est.update(0.0, fixes(R0, 0.0))
    C0_hat, P0 = line.forward(est.estimate()), est.covariance()
    v, w = np.array([0.8, 0.5]), np.array([0.1, -0.2])
    for k in range(steps):
        est.update(k * dt, [OdometryReading(i, k * dt, float(v[i]), float(w[i]))
                            for i in range(2)])
    est.update(steps * dt, [])
    P = est.covariance()
    rng = np.random.default_rng(3)
    samples = rng.multivariate_normal(C0_hat, P0, size=4000)
    R = np.array([line.inverse(c) for c in samples]).reshape(-1, 2, 3)
    for _ in range(steps):
        vs = v + sig_v * rng.standard_normal(R.shape[:2])
        ws = w + sig_w * rng.standard_normal(R.shape[:2])
        R[..., 0] += dt * vs * np.cos(R[..., 2])
        R[..., 1] += dt * vs * np.sin(R[..., 2])
        R[..., 2] += dt * ws
    C = np.array([line.forward(r) for r in R.reshape(-1, 6)])
    for k in np.flatnonzero(line.angle_mask):
        C[:, k] = np.unwrap(C[:, k])  # no spread by wrapping near +-pi
    spread = np.cov(C.T)
    # every variance within 12 % (sampling error about 2 %, linearization the rest) and
    # the drift it stands for far beyond the start's (the heading error's doing)
    np.testing.assert_allclose(np.diag(P), np.diag(spread), rtol=0.12)
    assert np.diag(P)[line.index("xc")] > 4 * P0[line.index("xc"), line.index("xc")]
    corr = spread / np.sqrt(np.outer(np.diag(spread), np.diag(spread)))
    corr_f = P / np.sqrt(np.outer(np.diag(P), np.diag(P)))
    np.testing.assert_allclose(corr_f, corr, atol=0.08)


def test_a_placement_error_is_a_full_shape_prior_fused_exactly():
    """Robots put down to 0.05 m and 2 deg each: the shape prior is that error through the
    shape rows of J (p, q, beta correlated), fused with the first fixes as a Kalman update."""
    sig_m, sig_rad = 0.05, math.radians(2.0)
    R = TRIANGLE.inverse(C0)
    est = ClusterEstimator(TRIANGLE, formation=C0, placement_sigma_m=sig_m,
                           placement_sigma_rad=sig_rad)
    est.update(0.0, fixes(R, 0.0))
    J = TRIANGLE.jacobian(R)
    P_fix = (J * np.tile([est.gps_var, est.gps_var, est.compass_var], 3)) @ J.T
    shape = [TRIANGLE.index(v) for v in ("p", "q", "beta")]
    Js = J[shape]
    prior = (Js * np.tile([sig_m**2, sig_m**2, sig_rad**2], 3)) @ Js.T
    assert abs(prior[0, 2]) > 0.1 * math.sqrt(prior[0, 0] * prior[2, 2])  # correlated
    H = np.eye(TRIANGLE.size)[shape]
    gain = P_fix @ H.T @ np.linalg.inv(H @ P_fix @ H.T + prior)
    expected = P_fix - gain @ H @ P_fix
    np.testing.assert_allclose(est.covariance(), expected, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="placement_sigma_m, placement_sigma_rad: give both"):
        ClusterEstimator(TRIANGLE, formation=C0, placement_sigma_m=0.05)


def test_a_scenario_places_its_robots_off_their_poses_as_it_says():
    d = load_scenario("paper-fig7").model_dump(mode="json")
    exact = Scenario.model_validate(d)
    d["initial"].update(placement_sigma_m=0.05, placement_sigma_deg=2.0)
    placed = Scenario.model_validate(d)
    cl = make_cluster(exact)
    R0 = initial_poses(exact, cl)
    np.testing.assert_array_equal(placed_poses(exact, cl), R0)  # 0: exactly on the poses
    offs = np.array([placed_poses(placed.model_copy(update={"seed": s}), cl) - R0
                     for s in range(400)]).reshape(-1, 3)
    np.testing.assert_allclose(offs.std(axis=0), [0.05, 0.05, math.radians(2.0)], rtol=0.08)
    np.testing.assert_allclose(offs.mean(axis=0), 0.0, atol=0.01)
    again = placed_poses(placed.model_copy(update={"seed": 3}), cl)
    np.testing.assert_array_equal(again, placed_poses(placed.model_copy(update={"seed": 3}), cl))
    # the simulated robots start there, and the cluster estimator takes it as its prior
    session = cs.sim.build_session(placed.model_copy(update={"seed": 3}))
    np.testing.assert_allclose(session.plant.true_poses().ravel(), again)
    d["estimator"] = {"type": "cluster", "formation_prior": True}
    est = make_estimator(Scenario.model_validate(d), cl.n, cl, cl.forward(R0))
    assert est._formation_var.shape == (3, 3)
    d["initial"]["placement_sigma_m"] = -1.0
    with pytest.raises(ValueError, match="placement_sigma_m"):
        Scenario.model_validate(d)
