"""Sensor errors beyond white noise, each checked against its definition.

The Gauss-Markov process against its variance, autocorrelation and exact transition over any
gap; GPS's correlated error against its variance, autocorrelation and cross-receiver
correlation; the compass's deviation curve and local disturbances against their formulas;
odometry's wheel-base scale and slip. Every check runs on fixed seeds (deterministic), with
tolerances a few standard errors of the estimate wide.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clusterspace.models.sensors import GPS, Compass, GaussMarkov, Odometry
from clusterspace.scenario.build import make_sensors
from clusterspace.scenario.schema import Scenario, load_scenario


def autocorrelation(x: np.ndarray, lag: int) -> float:
    """Sample autocorrelation of the columns of ``x`` (time along axis 0) at ``lag`` samples,
    for processes of known mean zero (a fitted mean would bias it low)."""
    return float((x[:-lag] * x[lag:]).mean() / (x * x).mean()) if lag else 1.0


def gps_errors(gps: GPS, n: int, times: np.ndarray, seed: int = 0) -> np.ndarray:
    """Fix minus truth for ``n`` robots at the origin, polled at ``times``: (len, n, 2)."""
    rng = np.random.default_rng(seed)
    P = np.zeros((n, 3))
    out = []
    for t in times:
        (batch,) = gps.poll_batch(float(t), P, None, rng)
        assert batch.robot.tolist() == list(range(n))
        out.append(batch.values)
    return np.array(out)


# ------------------------------------------------------------------------ Gauss-Markov
def test_gauss_markov_has_its_variance_and_exponential_autocorrelation():
    sigma, tau, dt = 2.0, 5.0, 0.5
    gm = GaussMarkov(sigma, tau, width=2)
    rng = np.random.default_rng(1)
    idx = np.arange(400)
    x = np.array([gm.sample(k * dt, idx, 400, rng) for k in range(200)])  # (time, chan, 2)
    assert x.var() == pytest.approx(sigma**2, rel=0.06)
    flat = x.reshape(200, -1)
    for lag in (1, 5, 10, 20):
        assert autocorrelation(flat, lag) == pytest.approx(math.exp(-lag * dt / tau), abs=0.03)


@pytest.mark.parametrize("gap", [0.1, 3.0, 20.0])
def test_gauss_markov_moves_exactly_over_any_gap(gap):
    # E[x(t + gap) | x(t)] = exp(-gap / tau) x(t), and the process stays stationary
    tau = 4.0
    gm = GaussMarkov(1.0, tau)
    rng = np.random.default_rng(2)
    idx = np.arange(20000)
    x0 = gm.sample(0.0, idx, idx.size, rng)[:, 0]
    x1 = gm.sample(gap, idx, idx.size, rng)[:, 0]
    slope = float((x0 * x1).sum() / (x0 * x0).sum())
    assert slope == pytest.approx(math.exp(-gap / tau), abs=0.02)
    assert x1.var() == pytest.approx(1.0, rel=0.04)


def test_gauss_markov_channels_keep_their_own_times():
    # a channel sampled rarely decorrelates by its own gap, not by the others' samples
    gm = GaussMarkov(1.0, 1.0)
    rng = np.random.default_rng(3)
    both = np.arange(2)
    first = gm.sample(0.0, both, 2, rng)
    for k in range(1, 50):
        gm.sample(0.01 * k, np.array([0]), 2, rng)  # channel 0 only, every 10 ms
    again = gm.sample(0.5, np.array([1]), 2, rng)
    # channel 1 moved once over 0.5 s: x = phi x0 + sqrt(1 - phi^2) z with the draw z above
    phi = math.exp(-0.5)
    z = (again[0, 0] - phi * first[1, 0]) / math.sqrt(1 - phi**2)
    assert abs(z) < 5  # a plausible standard normal draw, not an accumulation of 50 steps


def test_gauss_markov_with_infinite_time_is_a_held_random_offset_and_zero_sigma_draws_nothing():
    gm = GaussMarkov(3.0, math.inf)
    rng = np.random.default_rng(4)
    idx = np.arange(5000)
    x0 = gm.sample(0.0, idx, idx.size, rng)
    assert x0.var() == pytest.approx(9.0, rel=0.05)
    assert np.array_equal(gm.sample(100.0, idx, idx.size, rng), x0)
    quiet = GaussMarkov(0.0, 1.0)
    state = rng.bit_generator.state
    assert not quiet.sample(1.0, idx, idx.size, rng).any()
    assert rng.bit_generator.state == state


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"sigma": -1.0, "tau_s": 1.0}, "sigma"),
    ({"sigma": 1.0, "tau_s": 0.0}, "tau_s"),
    ({"sigma": 1.0, "tau_s": 1.0, "width": 0}, "width"),
])
def test_gauss_markov_refuses_bad_parameters_naming_them(kwargs, names):
    with pytest.raises(ValueError, match=names):
        GaussMarkov(**kwargs)


# ------------------------------------------------------------------------------ GPS
def test_gps_correlated_error_has_its_variance_autocorrelation_and_common_part():
    sigma, tau, rho, n = 1.0, 10.0, 0.6, 30
    gps = GPS(rate_hz=1.0, cep_m=0.0, stagger=False, correlated_sigma_m=sigma,
              correlation_time_s=tau, common_fraction=rho)
    e = gps_errors(gps, n, np.arange(3000.0))  # (time, robot, axis)
    assert e.var() == pytest.approx(sigma**2, rel=0.15)
    assert autocorrelation(e.reshape(len(e), -1), 10) == pytest.approx(math.exp(-1.0), abs=0.08)
    # correlation of two receivers' errors: the common share
    c = np.corrcoef(e[:, :, 0].T)
    pairs = c[np.triu_indices(n, 1)]
    assert pairs.mean() == pytest.approx(rho, abs=0.1)
    # so a relative position (what the shape is made of) errs less than an absolute one
    rel = e[:, 0] - e[:, 1]
    assert rel.var() == pytest.approx(2 * (1 - rho) * sigma**2, rel=0.15)


def test_gps_adds_white_noise_to_the_correlated_error():
    cep = 0.95
    white = GPS(rate_hz=1.0, cep_m=cep, stagger=False, correlated_sigma_m=0.5,
                correlation_time_s=20.0, common_fraction=0.0)
    e = gps_errors(white, 20, np.arange(2000.0), seed=5)
    assert e.var() == pytest.approx(0.25 + (cep / 1.1774) ** 2, rel=0.08)
    # the white part decorrelates within one fix, the correlated one does not
    expected = 0.25 * math.exp(-1 / 20.0) / (0.25 + (cep / 1.1774) ** 2)
    assert autocorrelation(e.reshape(len(e), -1), 1) == pytest.approx(expected, abs=0.05)


def test_gps_without_a_correlated_error_is_the_white_noise_model_draw_for_draw():
    times = np.arange(0.0, 20.0, 0.2)
    plain = GPS(rate_hz=5.0, cep_m=0.95, stagger=False)
    off = GPS(rate_hz=5.0, cep_m=0.95, stagger=False, correlated_sigma_m=0.0,
              correlation_time_s=7.0, common_fraction=0.5)
    assert np.array_equal(gps_errors(plain, 3, times), gps_errors(off, 3, times))


def test_gps_reset_forgets_the_correlated_error():
    times = np.arange(0.0, 5.0, 1.0)
    gps = GPS(rate_hz=1.0, cep_m=0.0, stagger=False, correlated_sigma_m=1.0, common_fraction=0.3)
    first = gps_errors(gps, 4, times, seed=6)
    gps.reset()
    assert np.array_equal(gps_errors(gps, 4, times, seed=6), first)


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"common_fraction": 1.5}, "common_fraction"),
    ({"correlation_time_s": 0.0}, "correlation_time_s"),
    ({"correlated_sigma_m": -0.1}, "correlated_sigma_m"),
])
def test_gps_refuses_bad_error_parameters_naming_them(kwargs, names):
    with pytest.raises(ValueError, match=names):
        GPS(**kwargs)


# --------------------------------------------------------------------------- compass
def compass_errors(compass: Compass, poses: np.ndarray, seed: int = 0) -> np.ndarray:
    """Reading minus true yaw (wrapped) for each pose (one robot per pose, read at once)."""
    (batch,) = compass.poll_batch(0.0, poses, None, np.random.default_rng(seed))
    err = batch.values[:, 0] - poses[:, 2]
    return (err + math.pi) % (2 * math.pi) - math.pi


def test_compass_deviation_follows_the_hard_and_soft_iron_curve():
    bias, (a1, b1), (a2, b2) = 0.01, (0.05, -0.03), (0.02, 0.015)
    c = Compass(sigma_rad=0.0, stagger=False, bias_rad=bias, hard_iron_rad=(a1, b1),
                soft_iron_rad=(a2, b2))
    yaw = np.linspace(-math.pi, math.pi, 73)
    poses = np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), yaw])
    curve = bias + a1 * np.cos(yaw) + b1 * np.sin(yaw) + a2 * np.cos(2 * yaw) + b2 * np.sin(2 * yaw)
    assert np.allclose(compass_errors(c, poses), curve, atol=1e-12)
    assert np.allclose(c.deviation(poses), curve, atol=1e-15)


def test_compass_disturbance_peaks_at_its_centre_and_fades_with_distance():
    peak, radius = math.radians(12.0), 4.0
    c = Compass(sigma_rad=0.0, stagger=False, disturbances=[(10.0, -5.0, radius, peak)])
    r = np.array([0.0, radius, 2 * radius, 6 * radius])
    poses = np.column_stack([10.0 + r, np.full(4, -5.0), np.full(4, 0.3)])
    expected = peak * np.exp(-r**2 / (2 * radius**2))
    assert np.allclose(compass_errors(c, poses), expected, atol=1e-12)


def test_compass_noise_averages_to_the_deviation():
    c = Compass(sigma_rad=math.radians(5.0), stagger=False, hard_iron_rad=(0.0, 0.1))
    poses = np.tile([0.0, 0.0, math.pi / 2], (20000, 1))  # sin(yaw) = 1: deviation 0.1
    err = compass_errors(c, poses, seed=7)
    assert err.mean() == pytest.approx(0.1, abs=4 * math.radians(5.0) / math.sqrt(err.size))
    assert err.std() == pytest.approx(math.radians(5.0), rel=0.03)


@pytest.mark.parametrize(("kwargs", "names"), [
    ({"hard_iron_rad": (0.1,)}, "hard_iron_rad"),
    ({"soft_iron_rad": (0.1, math.nan)}, r"soft_iron_rad\[1\]"),
    ({"disturbances": [(0.0, 0.0, 0.0, 0.1)]}, r"disturbances\[0\]"),
    ({"disturbances": [(0.0, 0.0, 1.0)]}, r"disturbances\[0\]"),
])
def test_compass_refuses_bad_error_parameters_naming_them(kwargs, names):
    with pytest.raises(ValueError, match=names):
        Compass(**kwargs)


# -------------------------------------------------------------------------- odometry
def odometry_readings(odo: Odometry, velocity, times, seed: int = 0) -> np.ndarray:
    """Readings ``(v, omega, vy)`` of one robot moving at the body velocity given: (len, 3)."""
    rng = np.random.default_rng(seed)
    V = np.array([velocity], dtype=float)
    out = []
    for t in times:
        (batch,) = odo.poll_batch(float(t), np.zeros((1, 3)), V, rng)
        out.append(batch.values[0])
    return np.array(out)


def test_odometry_turn_scale_is_the_wheel_base_error():
    odo = Odometry(sigma_v=0.0, sigma_omega=0.0, stagger=False, scale=1.02, turn_scale=0.95,
                   omega_bias=0.01)
    v, omega, vy = odometry_readings(odo, [0.5, 0.0, 0.4], [0.0, 0.05])[0]
    assert (v, vy) == (pytest.approx(1.02 * 0.5), 0.0)
    assert omega == pytest.approx(0.95 * 0.4 + 0.01)


def test_odometry_slip_is_a_correlated_relative_speed_error():
    sigma, tau, dt = 0.05, 2.0, 0.1
    odo = Odometry(rate_hz=1 / dt, sigma_v=0.0, sigma_omega=0.0, stagger=False,
                   slip_sigma=sigma, slip_time_s=tau)
    r = odometry_readings(odo, [1.0, 0.0, 0.2], np.arange(0.0, 2000.0, dt), seed=8)
    slip = r[:, 0] - 1.0
    assert slip.std() == pytest.approx(sigma, rel=0.1)
    assert autocorrelation(slip[:, None], 20) == pytest.approx(math.exp(-1.0), abs=0.08)
    assert np.allclose(r[:, 1], 0.2)  # slip is a speed error; the turn rate is untouched


# ------------------------------------------------------------------- both backends
def test_compiled_and_numpy_sensors_agree_with_every_error_on():
    def sensors(backend):
        return [
            GPS(rate_hz=5.0, cep_m=0.5, correlated_sigma_m=0.7, correlation_time_s=30.0,
                common_fraction=0.4, dropout=0.1, backend=backend),
            Compass(sigma_rad=0.05, bias_rad=0.01, hard_iron_rad=(0.03, -0.02),
                    soft_iron_rad=(0.01, 0.02), disturbances=[(1.0, 1.0, 2.0, 0.2)],
                    backend=backend),
            Odometry(sigma_v=0.01, sigma_omega=0.01, scale=1.01, turn_scale=0.98,
                     slip_sigma=0.03, slip_time_s=1.5, backend=backend),
        ]

    def run(backend):
        rng = np.random.default_rng(9)
        out = []
        ss = sensors(backend)
        for k in range(300):
            t = 0.01 * k
            P = np.column_stack([np.cos(np.arange(4.0) + t), np.sin(np.arange(4.0) * t),
                                 np.linspace(-3, 3, 4) + t])
            V = np.column_stack([np.full(4, 0.5), np.zeros(4), np.full(4, 0.1)])
            for s in ss:
                out += [(b.kind, b.t, b.robot.tolist(), b.values.tolist())
                        for b in s.poll_batch(t, P, V, rng)]
        return out

    numba_run, numpy_run = run("numba"), run("numpy")
    assert len(numba_run) > 200
    assert numba_run == numpy_run


# -------------------------------------------------------------------------- scenario
def test_scenario_sensor_errors_are_validated_and_reach_the_models():
    sc = load_scenario("paper-fig7")
    d = sc.model_dump(mode="json")
    d["sensors"]["gps"].update(correlated_sigma_m=1.2, correlation_time_s=300.0,
                               common_fraction=0.8)
    d["sensors"]["compass"].update(hard_iron_deg=[2.0, -1.0], soft_iron_deg=[0.5, 0.0],
                                   disturbances=[{"x": 3.0, "y": 4.0, "radius_m": 5.0,
                                                  "peak_deg": 10.0}])
    d["sensors"]["odometry"] = {"turn_scale": 1.03, "slip_sigma": 0.02, "slip_time_s": 3.0}
    gps, compass, odo = make_sensors(Scenario.model_validate(d))
    assert (gps.correlated_sigma_m, gps.correlation_time_s, gps.common_fraction) == (
        1.2, 300.0, 0.8)
    assert compass.hard_iron_rad == pytest.approx((math.radians(2.0), math.radians(-1.0)))
    assert compass.disturbances == ((3.0, 4.0, 5.0, pytest.approx(math.radians(10.0))),)
    assert (odo.turn_scale, odo.slip_sigma, odo.slip_time_s) == (1.03, 0.02, 3.0)
    for section, field, bad in (("gps", "common_fraction", 1.5),
                                ("gps", "correlation_time_s", 0.0),
                                ("compass", "hard_iron_deg", [1.0]),
                                ("odometry", "slip_sigma", -0.1)):
        broken = sc.model_dump(mode="json")
        broken["sensors"]["odometry"] = {}
        broken["sensors"][section][field] = bad
        with pytest.raises(ValueError, match=rf"sensors\.{section}\.{field}"):
            Scenario.model_validate(broken)
