"""The compiled (numba) kernels of the sensing, estimation and plant models against their
numpy reference paths: the same inputs give the same outputs, and a whole bundled scenario
gives the same metrics with ``CLUSTERSPACE_JIT=0`` and ``=1``."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clusterspace.models import FusedEstimator, RawEstimator
from clusterspace.models.estimators import _THM
from clusterspace.models.sensors import (
    CompassReading,
    GPSFix,
    MeasurementBatch,
    OdometryReading,
    PoseReading,
)

numba = pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[1]



@pytest.fixture(autouse=True)
def _compiled_backend_available(jit_on):
    """numba on for every test here, whatever CLUSTERSPACE_JIT the caller's shell has."""


def _stream(n: int, ticks: int, seed: int, dt: float = 0.05, late: float = 0.4,
            kinds=(GPSFix, CompassReading, OdometryReading, PoseReading)):
    """Random measurement traffic for ``n`` robots: per tick a few batches of random robots
    and kinds (some stamped up to ``late`` s in the past, some beyond the history, a few
    outliers and non-finite values), mixed with per-robot records; and a command."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-5, 5, (n, 3))
    out = []
    for k in range(ticks):
        t = k * dt
        truth[:, :2] += rng.normal(0, 0.05, (n, 2))
        truth[:, 2] += rng.normal(0, 0.05, n)
        items: list = []
        for _ in range(rng.integers(0, 5)):
            kind = kinds[rng.integers(len(kinds))]
            m = int(rng.integers(1, n + 1))
            robots = rng.permutation(n)[:m]
            r = rng.random()
            stamp = t - (rng.uniform(0, late) if r < 0.4 else (3.0 if r < 0.45 else 0.0))
            if rng.random() < 0.1:
                stamp = t + 0.01  # stamped ahead of t: capped
            if kind is GPSFix:
                vals = truth[robots, :2] + rng.normal(0, 0.8, (m, 2))
            elif kind is CompassReading:
                vals = truth[robots, 2:3] + rng.normal(0, 0.1, (m, 1))
            elif kind is PoseReading:
                vals = truth[robots] + rng.normal(0, 0.1, (m, 3))
            else:
                vals = rng.normal(0, 0.5, (m, 3))
                vals[rng.random(m) < 0.5, 2] = 0.0  # differential drive: no lateral speed
            if rng.random() < 0.05:
                vals[0, 0] += 40.0  # an outlier, for the gate
            if rng.random() < 0.02:
                vals[0, 0] = math.nan
            if rng.random() < 0.3:
                items += [kind(int(i), float(stamp), *map(float, row))
                          for i, row in zip(robots, vals, strict=True)]
            else:
                items.append(MeasurementBatch(kind, float(stamp), robots.astype(np.intp), vals))
        out.append((t, items, rng.normal(0, 0.3, (n, 3)) if rng.random() < 0.7 else None))
    return out


def _same(a, b):
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize("n", [1, 3, 50])
@pytest.mark.parametrize("settings", [
    {},
    {"history_s": 0.5, "coast_after": 0.2, "gate_sigma": None},
    {"history_s": 4.0, "gate_sigma": 3.0, "position_timeout": 0.8, "heading_timeout": 0.3},
])
def test_fused_kernels_equal_the_numpy_reference(n, settings):
    """Fused filter, numba against numpy, update by update: estimates, covariances, ages,
    faults (messages included), readiness, history (late fixes replayed against it)."""
    ref = FusedEstimator(n, backend="numpy", **settings)
    fast = FusedEstimator(n, backend="numba", **settings)
    assert (ref.backend, fast.backend) == ("numpy", "numba")
    faults = set()
    for t, items, cmd in _stream(n, 150, seed=n):
        _same(fast.update(t, items), ref.update(t, items))
        _same(fast.covariance(), ref.covariance())
        _same(fast.position_sigma(), ref.position_sigma())
        np.testing.assert_array_equal(fast.age(t), ref.age(t))
        assert fast.ready == ref.ready
        for tf in (t, t + 0.7, t + 20.0):
            assert fast.fault(tf) == ref.fault(tf)
            faults.add(ref.fault(tf))
        if cmd is not None:
            fast.command(t, cmd)
            ref.command(t, cmd)
            _same(fast._S[:, :23], ref._S[:, :23])
    assert ref.ready and len(faults) > 2  # several verdicts, not one


def test_fused_kernels_kept_heading_trigonometry_gives_the_same_bits():
    """The compiled filter keeps each robot's last mid-step heading with its cosine and sine
    (a robot that does not turn predicts along one heading): update by update it gives the
    same bits as a filter whose kept values are cleared before every call (each prediction
    evaluating its trigonometry afresh); robots that turn and robots at a zero heading
    included."""
    n = 12
    kept = FusedEstimator(n, backend="numba")
    fresh = FusedEstimator(n, backend="numba")
    hits = 0
    for k, (t, items, cmd) in enumerate(_stream(n, 120, seed=9, kinds=(GPSFix, CompassReading))):
        if k == 40:  # headings exactly zero (and -0.0) from here for robots 0 and 1
            items = [*items, CompassReading(0, t, 0.0), CompassReading(1, t, -0.0)]
        before = kept._S[:, _THM].copy()
        fresh._S[:, _THM] = np.nan
        a, b = kept.update(t, items), fresh.update(t, items)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(kept._S[:, :_THM], fresh._S[:, :_THM])
        hits += int((kept._S[:, _THM] == before).sum())
        if cmd is not None:
            cmd[: n // 2, 2] = 0.0  # half the robots do not turn
            fresh._S[:, _THM] = np.nan
            kept.command(t, cmd)
            fresh.command(t, cmd)
            np.testing.assert_array_equal(kept._S[:, :_THM], fresh._S[:, :_THM])
    assert hits > 100  # the kept values were used


def test_fused_kernels_history_grows_for_fast_updates():
    """Updates at 200 Hz with a 2 s history: each robot's ring grows past its first size,
    and late fixes from up to 1.9 s ago are still fused as the reference fuses them."""
    n = 3
    ref = FusedEstimator(n, backend="numpy")
    fast = FusedEstimator(n, backend="numba")
    rng = np.random.default_rng(4)
    for k in range(800):
        t = k * 0.005
        items = [CompassReading(i, t, 0.1 * i) for i in range(n)]
        if k % 40 == 0:
            items.append(MeasurementBatch(GPSFix, t - rng.uniform(0, 1.9), np.arange(n),
                                          rng.normal(0, 1, (n, 2))))
        items.append(OdometryReading(int(rng.integers(n)), t, 0.5, 0.1))
        _same(fast.update(t, items), ref.update(t, items))
        _same(fast.covariance(), ref.covariance())
    assert fast._H.shape[0] > 8 * 16  # grown: 2 s at 200 Hz is 400 records


@pytest.mark.parametrize("n", [1, 3, 50])
def test_raw_kernel_equals_the_numpy_reference(n):
    ref = RawEstimator(n, backend="numpy", position_timeout=0.3)
    fast = RawEstimator(n, backend="numba", position_timeout=0.3)
    for t, items, _ in _stream(n, 150, seed=10 + n):
        _same(fast.update(t, items), ref.update(t, items))
        np.testing.assert_array_equal(fast.age(t), ref.age(t))
        assert fast.ready == ref.ready
        for tf in (t, t + 0.5, t + 5.0):
            assert fast.fault(tf) == ref.fault(tf)
    assert ref.ready


@pytest.mark.parametrize("cls", [FusedEstimator, RawEstimator])
def test_a_list_of_batches_is_fused_as_the_same_records(cls):
    """What the simulated plant delivers (a list of batches only, a field sample's among
    them) gives the estimate the same measurements give as per-robot records, compiled and
    plain; the field samples are left alone."""
    from clusterspace.models.sensors import FieldSample

    rng = np.random.default_rng(3)
    n = 4
    ests = {(form, b): cls(n, backend=b) for form in ("batches", "records")
            for b in ("numba", "numpy")}
    for k in range(40):
        t = 0.1 * k
        batches = [
            MeasurementBatch(GPSFix, t - 0.05, rng.permutation(n)[:3].astype(np.intp),
                             rng.normal(0, 5, (3, 2))),
            MeasurementBatch(FieldSample, t, np.arange(n, dtype=np.intp), rng.random((n, 1))),
            MeasurementBatch(CompassReading, t, np.arange(n, dtype=np.intp),
                             rng.uniform(-4, 4, (n, 1))),
        ]
        records = [r for b in batches if b.kind is not FieldSample for r in b.records()]
        got = {key: est.update(t, batches if key[0] == "batches" else records)
               for key, est in ests.items()}
        for value in got.values():
            _same(value, got[("records", "numpy")])
    assert all(est.ready for est in ests.values())


@pytest.mark.parametrize("cls", [FusedEstimator, RawEstimator])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_bad_measurements_are_refused_naming_the_field_and_change_nothing(cls, backend):
    est = cls(3, backend=backend)
    est.update(0.0, [GPSFix(0, 0.0, 1.0, 2.0), CompassReading(0, 0.0, 0.1)])
    before = est.update(0.1, [])
    good = MeasurementBatch(GPSFix, 0.1, np.array([1]), np.array([[1.0, 1.0]]))
    bad = MeasurementBatch(GPSFix, 0.1, np.array([0, 3]), np.array([[1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(ValueError, match=r"measurement robot: expected an index in \[0, 3\)"):
        est.update(0.1, [good, bad])
    wide = MeasurementBatch(CompassReading, 0.1, np.array([1]), np.array([[1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"measurement values: expected shape \(1, 1\)"):
        est.update(0.1, [good, wide])
    floats = MeasurementBatch(GPSFix, 0.1, np.array([0.0]), np.array([[1.0, 1.0]]))
    with pytest.raises(ValueError, match="measurement robot"):
        est.update(0.1, [floats])
    _same(est.update(0.1, []), before)  # the refused updates left no trace


def test_unknown_backend_is_refused():
    for cls in (FusedEstimator, RawEstimator):
        with pytest.raises(ValueError, match="backend: expected"):
            cls(2, backend="fortran")


def _metrics(scenario: str, jit: str) -> dict:
    code = ("import json, sys; from clusterspace.sim import simulate; "
            f"_, m, _ = simulate({scenario!r}); json.dump(m, sys.stdout, default=float)")
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "CLUSTERSPACE_JIT": jit}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=600, check=True)
    return json.loads(out.stdout)


def _numbers(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            if k != "compute_time":  # wall-clock figures, not results
                yield from _numbers(v, f"{path}/{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _numbers(v, f"{path}[{i}]")
    elif isinstance(x, int | float) and not isinstance(x, bool):
        yield path, float(x)


def test_paper_fig7_metrics_are_the_same_compiled_and_plain():
    """A whole paper-fig7 run (sensors, fused or raw estimator, plant, controller) with
    ``CLUSTERSPACE_JIT=0`` (every numpy reference) and ``=1`` (the compiled kernels)."""
    plain, compiled = _metrics("paper-fig7", "0"), _metrics("paper-fig7", "1")
    a, b = dict(_numbers(plain)), dict(_numbers(compiled))
    assert a.keys() == b.keys() and len(a) > 10
    for key, x in a.items():
        assert (math.isnan(x) and math.isnan(b[key])) or abs(x - b[key]) <= 1e-9, key
    assert plain["variables"]["xc"]["mse_estimated"] > 0


def _sensor_pairs():
    from clusterspace.models.sensors import GPS, Compass, Odometry

    specs = [
        (GPS, {}), (GPS, {"cep_m": 0.0, "stagger": False}),
        (GPS, {"dropout": 0.3, "latency_s": 0.07, "outages": [(0.5, 0.9)]}),
        (Compass, {}), (Compass, {"sigma_rad": 0.0, "bias_rad": 0.3}),
        (Compass, {"dropout": 0.2, "latency_s": 0.02, "rate_hz": 37.0}),
        (Odometry, {}), (Odometry, {"sigma_v": 0.0, "scale": 1.1, "omega_bias": 0.05}),
        (Odometry, {"sigma_omega": 0.0, "dropout": 0.5}),
        (Odometry, {"sigma_v": 0.0, "sigma_omega": 0.0}),
    ]
    for cls, kw in specs:
        yield cls(**kw, backend="numpy"), cls(**kw, backend="numba")


@pytest.mark.parametrize("n", [1, 3, 50])
def test_sensor_kernels_equal_the_numpy_reference(n):
    """Every sensor polled at irregular times on moving robots: the same batches (times,
    robots, values) and the same random draws, compiled or plain."""
    for ref, fast in _sensor_pairs():
        assert (ref.backend, fast.backend) == ("numpy", "numba")
        r1, r2 = np.random.default_rng(n), np.random.default_rng(n)
        state = np.random.default_rng(100 + n)
        t, got = 0.0, 0
        for _ in range(300):
            t += state.uniform(0.0, 0.03)
            pose = state.uniform(-4, 4, (n, 3))
            vel = state.normal(0, 1, (n, 3))
            vel[state.random(n) < 0.3, 1] = 0.0
            a = ref.poll_batch(t, pose, vel, r1)
            b = fast.poll_batch(t, pose, vel, r2)
            assert [(x.kind, x.t) for x in a] == [(y.kind, y.t) for y in b]
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x.robot, y.robot)
                np.testing.assert_allclose(x.values, y.values, rtol=0, atol=1e-12)
                assert y.robot.dtype == np.intp and y.values.shape == x.values.shape
                got += len(x)
            assert ref.next_event() == fast.next_event()
        assert got > 0, type(ref).__name__
        assert r1.random() == r2.random()  # the same number of draws


@pytest.mark.parametrize("dt", [0.0, 0.003, 0.1, 1.37])
def test_robot_step_is_the_compiled_rollout_recursion(dt):
    """``robot.step`` (the rollout's numpy closed form, cut into pieces of at most 64 internal
    steps) ends where the compiled kernel's ``k`` steps end; ``dt = 0`` changes nothing."""
    import math

    from clusterspace.models import DifferentialDriveRobot, HolonomicRobot
    from clusterspace.models.rollout import Rollout

    robots = [DifferentialDriveRobot(3, tau=0.2, max_accel=1.0, max_angular_accel=4.0,
                                     max_step=0.005),
              HolonomicRobot(3, tau=0.1, max_speed=1.0, max_accel=0.7, max_step=0.005)]
    rng = np.random.default_rng(8)
    for robot in robots:
        s = robot.initial_state(rng.normal(size=(3, 3)))
        s = robot.step(s, rng.normal(size=(3, len(robot.command_names))), 0.3)  # moving
        cmd = rng.normal(size=(3, len(robot.command_names))) * 2
        cmd[1, 0] = np.inf  # non-finite: zero
        got = robot.step(s, cmd, dt)
        assert not np.shares_memory(got.pose, s.pose)
        if dt == 0:
            assert np.array_equal(got.pose, s.pose) and np.array_equal(got.velocity, s.velocity)
            continue
        k = max(1, math.ceil(dt / robot.max_step - 1e-9))
        _, _, want = Rollout(robot, dt / k, k, backend="numba")(s, cmd)
        np.testing.assert_allclose(got.pose, want.pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.velocity, want.velocity, rtol=0, atol=1e-12)
        assert not np.allclose(got.pose, s.pose)


def test_backend_auto_follows_the_jit_switch(jit_on, jit_off):
    from clusterspace.models.sensors import GPS

    assert FusedEstimator(2).backend == RawEstimator(2).backend == GPS().backend == "numba"
    jit_off()
    assert FusedEstimator(2).backend == RawEstimator(2).backend == GPS().backend == "numpy"
    for make in (FusedEstimator, RawEstimator):
        with pytest.raises(ValueError, match="numba"):
            make(2, backend="numba")
    with pytest.raises(ValueError, match="numba"):
        GPS(backend="numba")
