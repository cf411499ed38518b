"""Scalar fields, their samplers, least-squares field fits, and the cluster that navigates by
them (extremum seeking, contour and ridge following) in closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clusterspace.control.navigation import FieldNavigator, fit_field
from clusterspace.kinematics import cluster
from clusterspace.models import FusedEstimator
from clusterspace.models.fields import (
    FieldSensor,
    FieldSum,
    GaussianPlume,
    GridField,
    Ridge,
    Saddle,
)
from clusterspace.models.sensors import GPS, Compass, FieldSample, MeasurementBatch, batches_of
from clusterspace.scenario.schema import Scenario, ScenarioError, load_scenario
from clusterspace.sim import build_session, simulate

FIELDS = {
    "plume": GaussianPlume(center=(3.0, -2.0), peak=2.0, sigma=(6.0, 3.0), angle=0.7,
                           background=0.1),
    "two plumes": FieldSum([GaussianPlume((0.0, 0.0), 1.0, (4.0, 4.0)),
                            GaussianPlume((8.0, 3.0), -0.5, (2.0, 5.0), 1.1)]),
    "ridge": Ridge(point=(1.0, 2.0), angle=0.4, width=3.0, height=1.5, slope=0.02),
    "saddle": Saddle(center=(-1.0, 1.0), a=0.03, b=0.05, angle=-0.3),
}


@pytest.mark.parametrize("name", sorted(FIELDS))
def test_analytic_gradients_equal_central_differences(name):
    f = FIELDS[name]
    P = np.random.default_rng(3).uniform(-10, 10, (50, 2))
    h = 1e-5
    num = np.column_stack([(f.value(P + [h, 0]) - f.value(P - [h, 0])) / (2 * h),
                           (f.value(P + [0, h]) - f.value(P - [0, h])) / (2 * h)])
    np.testing.assert_allclose(f.gradient(P), num, atol=1e-8)


def test_a_plume_peaks_at_its_centre_and_a_sum_reports_the_highest_peak():
    f = FIELDS["plume"]
    assert f.value([3.0, -2.0])[0] == pytest.approx(2.1)
    np.testing.assert_allclose(f.gradient([3.0, -2.0]), [[0.0, 0.0]], atol=1e-15)
    two = FIELDS["two plumes"]
    np.testing.assert_array_equal(two.peak_position(), [0.0, 0.0])
    assert two.value([[0.0, 0.0]])[0] > two.value([[8.0, 3.0]])[0]


def test_a_ridge_is_highest_on_its_crest_line():
    r = Ridge(point=(0.0, 5.0), angle=math.radians(20), width=4.0, height=1.0)
    s = np.linspace(-30, 30, 7)
    crest = np.column_stack([s * math.cos(0.349066), 5 + s * math.sin(0.349066)])
    np.testing.assert_allclose(r.coordinates(crest)[1], 0.0, atol=1e-4)
    normal = np.array([-math.sin(math.radians(20)), math.cos(math.radians(20))])
    assert (r.value(crest) > r.value(crest + 2.0 * normal)).all()
    assert (r.value(crest) > r.value(crest - 2.0 * normal)).all()


def test_a_grid_field_is_exact_at_nodes_reproduces_a_plane_and_is_nan_outside(tmp_path):
    x, y = np.linspace(0, 10, 6), np.linspace(-5, 5, 11)
    X, Y = np.meshgrid(x, y)
    plane = 2.0 + 0.3 * X - 0.1 * Y
    g = GridField(x, y, plane)
    P = np.random.default_rng(1).uniform([0, -5], [10, 5], (40, 2))
    np.testing.assert_allclose(g.value(P), 2.0 + 0.3 * P[:, 0] - 0.1 * P[:, 1], atol=1e-12)
    assert np.isnan(g.value([[11.0, 0.0], [5.0, -6.0]])).all()
    csv = tmp_path / "survey.csv"
    rows = [f"{a},{b},{v}" for a, b, v in zip(X.ravel(), Y.ravel(), plane.ravel(), strict=True)]
    csv.write_text("x,y,value\n" + "\n".join(reversed(rows)) + "\n")  # any row order
    np.testing.assert_allclose(GridField.from_csv(csv).value(P), g.value(P), atol=1e-12)


@pytest.mark.parametrize(("text", "words"), [
    ("a,b,c\n1,2,3\n", "columns x, y, value"),
    ("x,y,value\n0,0,1\n1,0,1\n0,1,1\n", "regular grid"),
    ("x,y,value\n0,0,1\n1,0,oops\n", "line 3"),
])
def test_a_bad_grid_file_is_refused_naming_what_is_wrong(tmp_path, text, words):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=words):
        GridField.from_csv(p)


def test_bad_field_parameters_are_refused_naming_the_parameter():
    with pytest.raises(ValueError, match="sigma"):
        GaussianPlume(center=(0, 0), sigma=(1.0, -1.0))
    with pytest.raises(ValueError, match="width"):
        Ridge(width=0.0)
    with pytest.raises(ValueError, match="values: expected shape"):
        GridField([0, 1], [0, 1, 2], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="sigma"):
        FieldSensor(FIELDS["plume"], sigma=-0.1)


def test_the_field_sensor_samples_the_truth_plus_white_noise_at_its_rate():
    f = FIELDS["plume"]
    sensor = FieldSensor(f, rate_hz=2.0, sigma=0.05, stagger=False)
    rng = np.random.default_rng(5)
    P = np.array([[3.0, -2.0, 0.0], [5.0, 0.0, 1.0]])
    errors, stamps = [], []
    for k in range(4001):
        t = 0.01 * k
        for b in sensor.poll_batch(t, P, None, rng):
            assert b.kind is FieldSample
            errors.append(b.values[:, 0] - f.value(P[b.robot, :2]))
            stamps.append(b.t)
    e = np.concatenate(errors)
    assert len(stamps) == 81  # 40 s at 2 Hz, both robots in each batch
    assert abs(e.mean()) < 3 * 0.05 / math.sqrt(len(e))
    assert e.std() == pytest.approx(0.05, rel=0.15)
    # lag-1 autocorrelation of white noise is near zero
    r = np.corrcoef(e[:-2:2], e[2::2])[0, 1]
    assert abs(r) < 0.3


def test_no_reading_is_delivered_outside_a_grid_field():
    g = GridField(np.array([0.0, 10.0]), np.array([0.0, 10.0]), np.ones((2, 2)))
    sensor = FieldSensor(g, rate_hz=1.0, stagger=False)
    out = sensor.poll_batch(0.0, np.array([[5.0, 5.0, 0.0], [20.0, 5.0, 0.0]]), None,
                            np.random.default_rng(0))
    assert [b.robot.tolist() for b in out] == [[0]]


@settings(max_examples=40, deadline=None)
@given(st.floats(-3, 3), st.floats(-1, 1), st.floats(-1, 1), st.floats(-0.2, 0.2),
       st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.integers(0, 2**31))
def test_fits_recover_planes_and_quadrics_exactly(c0, gx, gy, hxx, hxy, hyy, seed):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-5, 5, (12, 2))
    center = np.array([0.5, -0.5])
    d = P - center
    plane = c0 + d @ [gx, gy]
    f = fit_field(P, plane, center, quadratic=False)
    assert f.value == pytest.approx(c0, abs=1e-9)
    np.testing.assert_allclose(f.gradient, [gx, gy], atol=1e-9)
    H = np.array([[hxx, hxy], [hxy, hyy]])
    quad = plane + 0.5 * np.einsum("ki,ij,kj->k", d, H, d)
    q = fit_field(P, quad, center, quadratic=True)
    np.testing.assert_allclose(q.gradient, [gx, gy], atol=1e-8)
    np.testing.assert_allclose(q.hessian, H, atol=1e-8)


def test_a_fit_needs_samples_that_pin_it_down():
    assert fit_field([[0, 0], [1, 0]], [1.0, 2.0]) is None  # two samples
    line = np.column_stack([np.linspace(0, 4, 9), np.zeros(9)])
    assert fit_field(line, line[:, 0], quadratic=False) is None  # all on one line
    three_spots = np.repeat([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]], 4, axis=0)
    assert fit_field(three_spots, np.arange(12.0), quadratic=True) is None
    assert fit_field(three_spots, np.arange(12.0), quadratic=False) is not None
    with pytest.raises(ValueError, match="values: expected 3"):
        fit_field(three_spots[:3], [1.0, 2.0])


def test_batches_of_keeps_only_the_kinds_a_reader_asks_for():
    ms = [MeasurementBatch(FieldSample, 0.0, np.array([0]), np.array([[0.4]])),
          MeasurementBatch(FieldSample, 0.0, np.array([1]), np.array([[0.5]]))]
    from clusterspace.models.sensors import GPSFix
    ms.append(GPSFix(0, 0.0, 1.0, 2.0))
    ms.append(FieldSample(1, 0.5, 0.7))
    kept = batches_of(ms, (GPSFix,))
    assert [b.kind for b in kept] == [GPSFix]
    assert [b.kind for b in batches_of(ms)] == [FieldSample, FieldSample, GPSFix, FieldSample]


def test_estimators_ignore_field_samples_beside_the_fixes():
    rng = np.random.default_rng(2)
    P = np.array([[0.0, 0.0, 0.1], [3.0, 1.0, -0.2], [1.0, 4.0, 0.5]])
    gps, compass = GPS(cep_m=0.5, stagger=False), Compass(sigma_rad=0.05, stagger=False)
    sampler = FieldSensor(FIELDS["plume"], rate_hz=5.0, sigma=0.01, stagger=False)
    a, b = FusedEstimator(3), FusedEstimator(3)
    for k in range(30):
        t = 0.1 * k
        fixes = gps.poll_batch(t, P, None, rng) + compass.poll_batch(t, P, None, rng)
        samples = sampler.poll_batch(t, P, None, rng)
        Ra = a.update(t, fixes)
        Rb = b.update(t, samples + fixes + samples)
        np.testing.assert_array_equal(Ra, Rb)


def _field_scenario(**changes) -> Scenario:
    d = load_scenario("plume-3").model_dump()
    for key, value in changes.items():
        section, _, field = key.partition(".")
        if field:
            d[section][field] = value
        else:
            d[section] = value
    return Scenario.model_validate(d)


def test_a_reactive_motion_sees_each_ticks_measurements_and_estimate_before_its_setpoint():
    s = build_session(_field_scenario(duration=10.0))
    calls = []
    inner = s.desired

    class Spy:
        def observe(self, t, measurements, R_hat):
            calls.append(("observe", t, sum(1 for b in batches_of(measurements, (FieldSample,))
                                            for _ in b.robot), R_hat is not None))
            inner.observe(t, measurements, R_hat)

        def __call__(self, t):
            calls.append(("setpoint", t))
            return inner(t)

    s.desired = Spy()
    calls.clear()
    for _ in range(20):
        s.step()
    s.close()
    observed = [c for c in calls if c[0] == "observe"]
    assert len(observed) == 20
    assert all(a[0] == "observe" and b[0] == "setpoint" and a[1] == b[1]
               for a, b in zip(calls[::2], calls[1::2], strict=True))
    assert sum(c[2] for c in observed) >= 3 * 2 * 2 - 3  # 3 samplers at 2 Hz over 2 s
    assert observed[-1][3]  # the estimate is there once the filter is ready


def test_the_navigator_holds_until_a_fit_exists_and_never_leads_by_more_than_lead():
    tri = cluster("triangle3")
    C0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0, 4.0, math.pi / 3])
    nav = FieldNavigator(tri, C0, mode="extremum", speed=1.0, gain=100.0, lead=1.5)
    R = tri.inverse(C0)
    P = R.reshape(3, 3)[:, :2]
    nav.observe(0.0, [], R)
    assert nav.fit is None
    C, dC = nav(0.0)
    np.testing.assert_array_equal(dC, 0.0)
    ramp = MeasurementBatch(FieldSample, 0.0, np.arange(3), (P[:, 0] * 0.1)[:, None])
    nav.observe(0.0, [ramp], R)
    np.testing.assert_allclose(nav.fit.gradient, [0.1, 0.0], atol=1e-12)
    for k in range(1, 40):  # the estimate stands still: the setpoint goes at most 1.5 m ahead
        C, dC = nav(0.1 * k)
    assert math.hypot(C[0], C[1]) == pytest.approx(1.5)
    np.testing.assert_array_equal(dC, 0.0)
    np.testing.assert_array_equal(C[2:], C0[2:])  # shape and heading held


@pytest.mark.parametrize(("kwargs", "words"), [
    ({"mode": "spiral"}, "mode"), ({"mode": "contour"}, "level"), ({"speed": 0.0}, "speed"),
    ({"direction": 2}, "direction"),
])
def test_bad_navigator_arguments_are_refused_naming_them(kwargs, words):
    tri = cluster("triangle3")
    with pytest.raises(ValueError, match=words):
        FieldNavigator(tri, np.zeros(9), **kwargs)


@pytest.mark.parametrize(("changes", "words"), [
    ({"field": None}, "needs a \\[field\\] section"),
    ({"sensors.field": None}, "needs a \\[sensors.field\\] section"),
    ({"desired.mode": "contour"}, "level"),
    ({"desired.values": {"r": 1.0}}, "desired.values.r"),
    ({"field": {"type": "plumes", "plumes": []}}, "plumes"),
])
def test_bad_field_scenarios_are_refused_naming_the_field(changes, words):
    with pytest.raises((ValueError, ScenarioError), match=words):
        _field_scenario(**changes)


def test_plume_3_finds_the_peak_and_stays_within_2_m_of_it():
    rec, metrics, _ = simulate("plume-3")
    m = metrics["field"]
    assert m["peak_m"] == [60.0, 40.0]
    assert m["peak_distance_final_m"] < 2.0, m
    t = np.asarray(rec.t)
    R = np.asarray(rec.R_true).reshape(len(t), 3, 3)[:, :, :2].mean(axis=1)
    late = t >= m["within_2m_at_s"] + 30.0
    assert late.sum() > 300
    assert np.hypot(*(R[late] - [60.0, 40.0]).T).max() < 2.0
    # and the formation held on the way (the shape the gradient is measured with)
    v = metrics["variables"]
    assert v["p"]["mse_true"] < 0.05 and v["beta"]["mse_true"] < 0.01, v


def test_contour_following_holds_the_level_within_5_percent():
    sc = _field_scenario(duration=200.0, scoring={"start": 100.0})
    d = sc.desired.model_copy(update={"mode": "contour", "level": 0.5, "gain": 0.5})
    sc = sc.model_copy(update={"desired": d})
    rec, metrics, _ = simulate(sc)
    m = metrics["field"]
    assert m["level"] == 0.5
    assert m["level_error_max"] < 0.05, m
    # and it travels along the contour rather than standing on it
    t = np.asarray(rec.t)
    R = np.asarray(rec.R_true).reshape(len(t), 3, 3)[:, :, :2].mean(axis=1)
    assert np.hypot(*(R[-1] - R[t.searchsorted(100.0)])) > 30.0


def test_ridge_following_rides_the_crest():
    sc = _field_scenario(duration=150.0, scoring={"start": 60.0},
                         field={"type": "ridge", "point": [0.0, 5.0], "angle": 20.0,
                                "width": 10.0, "height": 1.0})
    d = sc.desired.model_copy(update={"mode": "ridge", "gain": 50.0})
    sc = sc.model_copy(update={"desired": d})
    rec, metrics, _ = simulate(sc)
    m = metrics["field"]
    assert m["crest_offset_max_m"] < 3.0, m
    t = np.asarray(rec.t)
    R = np.asarray(rec.R_true).reshape(len(t), 3, 3)[:, :, :2].mean(axis=1)
    heading = R[-1] - R[t.searchsorted(60.0)]
    assert heading[0] > 30.0  # east along the crest, as initial_heading = 0 says
    assert abs(math.degrees(math.atan2(heading[1], heading[0])) - 20.0) < 5.0


def test_kayaks_find_the_plumes_peak_with_boat_dynamics_in_current_and_wind():
    rec, metrics, _ = simulate("kayaks-plume")
    m = metrics["field"]
    assert m["within_2m_at_s"] is not None and m["peak_distance_final_m"] < 2.0, m
    t = np.asarray(rec.t)
    R = np.asarray(rec.R_true).reshape(len(t), 3, 3)[:, :, :2].mean(axis=1)
    after = t >= m["within_2m_at_s"] + 10.0
    assert after.sum() > 200
    assert np.hypot(*(R[after] - [60.0, 40.0]).T).max() < 2.0
    # the boats are driven by forces (the partitioned law) and hold the triangle while seeking
    assert metrics["controller"].startswith("partitioned")
    assert metrics["variables"]["p"]["mse_true"] < 0.01
