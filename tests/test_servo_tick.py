"""The servo tick's estimate-to-command part as one compiled call (FusedServoTick) against the
parts called one by one: the compiled parts (equal bit for bit) and the numpy reference parts
(equal to rounding), on random measurement batches and through whole sessions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clusterspace.control.controller import REASONS, ClusterController
from clusterspace.loop import servo as sv
from clusterspace.loop.servo import FusedServoTick
from clusterspace.models.estimators import RawEstimator
from clusterspace.models.sensors import CompassReading, GPSFix, MeasurementBatch
from clusterspace.sim import build_session

pytestmark = pytest.mark.skipif(
    not FusedServoTick.applies(*(lambda s: (s.estimator, s.cluster, s.controller))(
        build_session("paper-fig7"))), reason="needs numba (the compiled parts)")


def _controller_like(ctrl: ClusterController, backend: str) -> ClusterController:
    return ClusterController(ctrl.cluster, ctrl.gains, feedforward=ctrl.feedforward,
                             limits=ctrl.limits, condition_limit=ctrl.condition_limit,
                             jacobian_every=ctrl.jacobian_every, backend=backend)


def _random_batches(rng: np.random.Generator, t: float, n: int) -> list[MeasurementBatch]:
    """A tick's batches: GPS and compass of random robots, some late, some non-finite."""
    out = []
    for kind, width in ((GPSFix, 2), (CompassReading, 1)):
        for _ in range(rng.integers(0, 3)):
            robots = rng.permutation(n)[: rng.integers(1, n + 1)]
            vals = rng.normal(0.0, 5.0, (robots.size, width))
            if kind is CompassReading:
                vals *= 2.0  # headings beyond pi, wrapped by the estimator
            if rng.random() < 0.1:
                vals[rng.integers(robots.size), 0] = math.nan
            stamp = t - rng.choice([0.0, 0.05, 0.4, 1.5])  # late ones and stale ones
            out.append(MeasurementBatch(kind, stamp, robots, vals))
    return out


@pytest.mark.parametrize("every", [1, 3])
def test_fused_servo_tick_equals_the_parts_on_random_batches(every):
    s = build_session("paper-fig7")
    ctrl = ClusterController(s.cluster, s.controller.gains,
                             feedforward=s.controller.feedforward, limits=s.controller.limits,
                             jacobian_every=every)
    est = RawEstimator(s.cluster.n, position_timeout=0.5, heading_timeout=0.5)
    servo = FusedServoTick(est, s.cluster, ctrl, s.dt)
    # the references: the compiled parts, and the numpy parts, called one by one
    refs = [(RawEstimator(s.cluster.n, position_timeout=0.5, heading_timeout=0.5,
                          backend=b), _controller_like(ctrl, b)) for b in ("numba", "numpy")]
    states = [c.initial_state() for _, c in refs]
    rng = np.random.default_rng(7)
    stages = set()
    for k in range(400):
        t = 0.1 * k
        batches = _random_batches(rng, t, s.cluster.n)
        if k < 3:  # robot 0's fix alone first: not ready
            batches = [MeasurementBatch(GPSFix, t, np.array([0]), np.ones((1, 2)))]
        C_des = s.cluster.forward(rng.normal(0.0, 5.0, s.cluster.size))
        dC_des = rng.normal(0.0, 0.3, s.cluster.size)
        if k % 37 == 5:
            C_des[2] = math.nan  # the controller's "no input"
        stage, out, code, kappa, scale, sat, guard = servo(t, batches, C_des, dC_des)
        stages.add(stage)
        for j, ((e, c), exact) in enumerate(zip(refs, (True, False), strict=True)):
            R = e.update(t, batches)
            expected = sv.NOT_READY if not e.ready else (
                sv.UNFIT if e.fault(t) is not None else sv.CONTROLLED)
            assert stage == expected
            if stage >= sv.UNFIT:
                assert np.array_equal(out[sv.R_HAT], R)
            if stage != sv.CONTROLLED:
                states[j] = c.initial_state()
                continue
            C_hat = s.cluster.forward(R)
            dR, states[j], info = c.step(states[j], C_hat, C_des, dC_des, s.dt)
            check = np.array_equal if exact else (lambda a, b: np.allclose(a, b, 1e-11, 1e-12))
            assert check(out[sv.C_HAT], C_hat)
            assert REASONS[code] == info.reason
            if info.reason == "no input":
                states[j] = c.initial_state()
                continue
            assert check(out[sv.CONTROL], dR)
            assert check(np.array([kappa, scale]), np.array([info.condition, info.scale]))
            assert (sat, guard) == (info.saturated, info.guard_active)
        if stage != sv.CONTROLLED or REASONS[code] == "no input":
            servo.reset()
        else:  # the servo's own state is the controller's
            held = servo.state()
            assert held.tick == states[0].tick
            assert np.array_equal(held.integral, states[0].integral)
            assert np.array_equal(held.e_prev, states[0].e_prev)
            assert np.array_equal(held.de_filtered, states[0].de_filtered)
    assert {sv.NOT_READY, sv.UNFIT, sv.CONTROLLED} <= stages


def _records_equal(a, b) -> None:
    assert a.t == b.t and a.reason == b.reason and a.held == b.held
    assert a.saturated == b.saturated
    assert a.condition == b.condition or (math.isnan(a.condition) and math.isnan(b.condition))
    for f in ("R_hat", "C_hat", "C_des", "dR_cmd", "commands"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            assert np.array_equal(x, y, equal_nan=True), f


def test_sessions_with_and_without_the_fused_servo_tick_record_the_same_ticks():
    fused, parts = build_session("paper-fig7"), build_session("paper-fig7")
    parts._fused_servo = lambda: None  # the parts one by one
    motion, bad = fused.desired, np.full(fused.cluster.size, np.nan)

    def sometimes_nan(t):  # a non-finite setpoint for 1 s: the controller's "no input"
        return (bad, bad * 0) if 40.05 < t < 41.05 else motion(t)

    fused.desired = parts.desired = sometimes_nan
    for k in range(700):
        if k == 300:  # a latched hold, then a release: zero commands, a reset controller
            fused.hold("pilot")
            parts.hold("pilot")
        if k == 320:
            fused.release()
            parts.release()
        a, b = fused.step(), parts.step()
        _records_equal(a, b)
        if k == 405:
            assert a.reason == "controller: no input"
    assert fused._servo is not None  # the fast path ran
    assert {r.reason for r in fused.run(10)} == {""}


def test_a_session_goes_on_from_the_same_controller_state_across_the_two_paths():
    fused, parts = build_session("paper-fig7"), build_session("paper-fig7")
    parts._fused_servo = lambda: None
    motion = fused.desired

    class Observing:  # a reactive motion sees every estimate: the parts' path
        def __call__(self, t):
            return motion(t)

        def observe(self, t, measurements, R_hat):
            pass

    for k in range(250):
        if k == 120:
            fused.desired = Observing()
        if k == 180:
            fused.desired = motion
        _records_equal(fused.step(), parts.step())
        assert (fused._servo is None) == (120 <= k < 180)


def test_a_measurement_naming_no_robot_raises_the_estimators_error_and_changes_nothing():
    s = build_session("paper-fig7")
    servo = FusedServoTick(s.estimator, s.cluster, s.controller, s.dt)
    C, dC = s.desired(0.0)
    good = [MeasurementBatch(GPSFix, 0.0, np.array([0, 1, 2]), np.ones((3, 2))),
            MeasurementBatch(CompassReading, 0.0, np.array([0, 1, 2]), np.zeros((3, 1)))]
    assert servo(0.0, good, C, dC)[0] == sv.CONTROLLED
    before = s.estimator.estimate(), servo.state()
    bad = [MeasurementBatch(GPSFix, 0.1, np.array([0, 7]), np.full((2, 2), 9.0))]
    with pytest.raises(ValueError, match=r"measurement robot: expected an index in \[0, 3\)"):
        servo(0.1, bad, C, dC)
    assert np.array_equal(s.estimator.estimate(), before[0])
    assert servo.state().tick == before[1].tick


def test_a_held_tick_estimates_and_runs_kin_but_leaves_the_controller_alone():
    s = build_session("paper-fig7")
    servo = FusedServoTick(s.estimator, s.cluster, s.controller, s.dt)
    C, dC = s.desired(0.0)
    meas = [MeasurementBatch(GPSFix, 0.0, np.array([0, 1, 2]),
                             np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]])),
            MeasurementBatch(CompassReading, 0.0, np.array([0, 1, 2]), np.zeros((3, 1)))]
    stage, out, *_ = servo(0.0, meas, C, dC, control=False)
    assert stage == sv.HELD
    assert np.array_equal(out[sv.C_HAT], s.cluster.forward(out[sv.R_HAT]))
    assert servo.state().tick == 0 and servo.state().e_prev is None


def test_set_state_names_a_field_of_the_wrong_shape():
    s = build_session("paper-fig7")
    servo = FusedServoTick(s.estimator, s.cluster, s.controller, s.dt)
    state = s.controller.initial_state()
    bad = type(state)(3, np.zeros(4), None, np.zeros(9))
    with pytest.raises(ValueError, match=r"state.integral: expected shape \(9,\)"):
        servo.set_state(bad)


def test_parts_without_compiled_forms_take_the_parts_path():
    s = build_session("paper-fig7")
    numpy_est = RawEstimator(s.cluster.n, backend="numpy")
    assert not FusedServoTick.applies(numpy_est, s.cluster, s.controller)
    numpy_ctrl = _controller_like(s.controller, "numpy")
    assert not FusedServoTick.applies(s.estimator, s.cluster, numpy_ctrl)
    with pytest.raises(ValueError, match="FusedServoTick: expected a compiled RawEstimator"):
        FusedServoTick(numpy_est, s.cluster, s.controller, s.dt)


def _servo(s):
    est = RawEstimator(s.cluster.n)
    return FusedServoTick(est, s.cluster, s.controller, s.dt), est


def test_records_and_a_field_sample_among_the_batches_give_what_the_batches_give():
    from clusterspace.models.sensors import FieldSample

    s = build_session("paper-fig7")
    (a, est_a), (b, est_b) = _servo(s), _servo(s)
    C, dC = s.desired(0.0)
    xy = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 3.0]])
    batches = [MeasurementBatch(GPSFix, 0.0, np.array([0, 1, 2]), xy),
               MeasurementBatch(CompassReading, 0.0, np.array([2, 0, 1]),
                                np.array([[0.1], [4.0], [-0.2]]))]
    mixed = [GPSFix(i, 0.0, *xy[i]) for i in range(3)] + [
        MeasurementBatch(FieldSample, 0.0, np.array([1]), np.array([[7.0]])), batches[1]]
    got_a, got_b = a(0.0, batches, C, dC), b(0.0, mixed, C, dC)
    assert got_a[0] == got_b[0] == sv.CONTROLLED
    assert np.array_equal(got_a[1], got_b[1])
    assert np.array_equal(est_a.estimate(), est_b.estimate())
    assert est_a.estimate()[2] == pytest.approx(4.0 - 2 * math.pi)  # the heading wrapped


def test_a_batch_whose_values_do_not_fit_its_kind_has_no_packed_form_and_raises_naming_them():
    s = build_session("paper-fig7")
    servo, est = _servo(s)
    bad = MeasurementBatch(GPSFix, 0.0, np.array([0, 1]), np.zeros((2, 3)))
    assert bad.packed is None
    good = MeasurementBatch(CompassReading, 0.0, np.array([0, 1, 2]), np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"measurement values: expected shape \(2, 2\)"):
        servo(0.0, [good, bad], *s.desired(0.0))
    assert np.isnan(est.estimate()).all()  # nothing taken, not even the good batch
    with pytest.raises(ValueError, match=r"measurement values: expected shape \(2, 2\)"):
        est.update(0.0, [good, bad])


def test_the_packed_form_of_a_batch_is_its_kind_stamp_robots_and_values():
    b = MeasurementBatch(CompassReading, 2.5, np.array([2, 0]), np.array([[0.5], [-1.0]]))
    assert b.packed.tolist() == [1.0, 2.5, 2.0, 2.0, 0.0, 0.5, -1.0]
    many = MeasurementBatch(GPSFix, 1.0, np.arange(20), np.arange(40.0).reshape(20, 2))
    assert many.packed.tolist() == [0.0, 1.0, 20.0, *range(20), *np.arange(40.0)]
    assert MeasurementBatch(GPSFix, 1.0, np.array([0.0]), np.ones((1, 2))).packed is None


def test_the_stream_of_a_tick_is_its_batches_packed_forms_one_after_the_other():
    """``_stream`` joins the packed forms' bytes: the same floats as their concatenation,
    float64 whatever the values' dtype (integers too), read-only; None when a batch has no
    packed form."""
    from clusterspace.models.estimators import _stream

    batches = [
        MeasurementBatch(GPSFix, 1.0, np.array([0, 2]), np.array([[1.5, -2.0], [3.0, 4.0]])),
        MeasurementBatch(CompassReading, 1.0, np.array([1]), np.array([[7]])),  # integer
        MeasurementBatch(GPSFix, 1.5, np.arange(12), np.arange(24).reshape(12, 2)),
    ]
    got = _stream(batches)
    want = np.concatenate([b.packed for b in batches])
    assert got.dtype == np.float64 and not got.flags.writeable
    assert np.array_equal(got, want) and got.size == 9 + 5 + 39
    assert _stream([]).size == 0 and not _stream([]).flags.writeable
    bad = MeasurementBatch(GPSFix, 1.0, np.array([0.0]), np.ones((1, 2)))  # float robot index
    assert _stream([batches[0], bad]) is None
    est = RawEstimator(3)
    est.update(1.5, batches[:2])
    R = est._R.reshape(3, 3)
    assert R[0, :2].tolist() == [1.5, -2.0] and R[2, :2].tolist() == [3.0, 4.0]
    from clusterspace.base import wrap_angle_float

    assert R[1, 2] == wrap_angle_float(7.0)  # the integer heading, read as a float, wrapped


def test_a_batch_whose_time_is_not_a_number_is_refused_naming_it():
    est = RawEstimator(2)
    good = MeasurementBatch(GPSFix, 0.0, np.array([0, 1]), np.zeros((2, 2)))
    est.update(0.0, [good])
    before = est.update(0.0, [])
    bad = MeasurementBatch(GPSFix, "x", np.array([0]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="measurement t: expected a number, got 'x'"):
        est.update(0.1, [bad])
    np.testing.assert_array_equal(est.update(0.1, []), before)  # nothing was changed
