"""The ``planar`` cluster's compiled kernels against their numpy references.

For one configuration (a 1-D float64 contiguous array, ENU convention) ``forward``,
``robot_velocity`` and ``condition`` of :class:`~clusterspace.kinematics.planar.PlanarCluster`
run numba-compiled loops over the robots (:func:`planar_forward_into`,
:func:`planar_robot_velocity_into`, :func:`planar_condition`); the batched numpy methods
(``_forwardn``, ``_robot_velocityn``, ``_conditionn``) are the reference. Each kernel is
checked against its reference on random formations of 2 to 1000 robots, with headings and the
cluster orientation at and next to +-pi, robot 1 next to and at the centroid (d -> 0, d = 0),
NaN and inf; and the public API (``cluster.forward`` and the others, and the controller's
J^-1 operator) is checked to take the compiled path and to keep every error of the numpy one.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import clusterspace as cs
from clusterspace.base import SingularConfigurationError, wrap_angle_array
from clusterspace.control.controller import ExactInverse, InverseJacobianAt
from clusterspace.kinematics import planar
from clusterspace.kinematics.cluster import Cluster
from clusterspace.kinematics.planar import (
    PlanarCluster,
    planar_condition,
    planar_extreme_eigenvalues,
    planar_forward_into,
    planar_kernels,
    planar_robot_velocity_into,
)

SIZES = [2, 3, 4, 7, 50, 1000]
CASES = ["random", "headings at +-pi", "thc near +pi", "thc near -pi", "d near 0",
         "far away", "tiny"]
KERNELS = planar_kernels()
needs_numba = pytest.mark.skipif(KERNELS is None, reason="numba not installed")

_CLUSTERS: dict[tuple[int, str], PlanarCluster] = {}


def clusters(n: int) -> tuple[PlanarCluster, PlanarCluster]:
    """The cluster with the compiled kernels and its numpy reference (built once)."""
    for backend in ("auto", "numpy"):
        if (n, backend) not in _CLUSTERS:
            _CLUSTERS[n, backend] = PlanarCluster(n, backend=backend)
    return _CLUSTERS[n, "auto"], _CLUSTERS[n, "numpy"]


def robot_poses(rng: np.random.Generator, n: int, case: str) -> np.ndarray:
    """Random robot poses of ``n`` robots, shaped by ``case``."""
    scale = {"far away": 1.0, "tiny": 1e-4}.get(case, 4.0)
    P = rng.normal(scale=scale, size=(n, 3))
    if case == "far away":
        P[:, :2] += rng.uniform(-1e6, 1e6, 2)
    P[:, 2] = rng.uniform(-math.pi, math.pi, n)
    if case == "headings at +-pi":
        P[:, 2] = rng.choice([math.pi, -math.pi, math.nextafter(math.pi, 0.0),
                              math.nextafter(-math.pi, 0.0), 3 * math.pi, -3 * math.pi], n)
    if case in ("thc near +pi", "thc near -pi", "d near 0"):
        # robot 1 where the offset from the centroid is v (x1 solves x1 - mean = v)
        eps = float(rng.choice([1e-17, 1e-15, 1e-12]))
        if case == "d near 0":
            v = rng.normal(size=2) * float(rng.choice([1e-6, 1e-10, 1e-14]))
        else:
            v = np.array([-rng.uniform(0.5, 3.0), eps if case == "thc near +pi" else -eps])
        others = P[1:, :2].sum(axis=0) / n
        P[0, :2] = (v + others) / (1.0 - 1.0 / n)
    return P.ravel()


def assert_same_cluster_vector(got: np.ndarray, ref: np.ndarray, cl: PlanarCluster) -> None:
    """Equal to ~1e-12 relative to the vector's scale; angles compared on the circle."""
    angles = cl.angle_mask
    scale = 1.0 + float(np.max(np.abs(ref[~angles])))
    np.testing.assert_allclose(got[~angles], ref[~angles], rtol=1e-12, atol=1e-13 * scale)
    np.testing.assert_allclose(wrap_angle_array(got[angles] - ref[angles]), 0.0,
                               atol=1e-12 * scale)
    assert np.all((got[angles] > -math.pi) & (got[angles] <= math.pi))


def reference_condition(ref: PlanarCluster, C: np.ndarray) -> float:
    """``condition`` through the numpy reference (``_conditionn`` and the public clamp)."""
    return float(ref.condition(C))


# ------------------------------------------------------------------ kernels = reference
@needs_numba
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.sampled_from(SIZES), case=st.sampled_from(CASES), seed=st.integers(0, 2**32 - 1))
def test_forward_kernel_equals_the_numpy_reference(n, case, seed):
    cl, ref = clusters(n)
    R = robot_poses(np.random.default_rng(seed), n, case)
    out = np.empty(cl.size)
    assert KERNELS.forward_into(R, out)
    assert_same_cluster_vector(out, ref.forward(R), cl)


@needs_numba
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.sampled_from(SIZES), case=st.sampled_from(CASES), seed=st.integers(0, 2**32 - 1),
       d=st.sampled_from([None, 1e-3, 1e-9, 1e-15, -1e-9, 0.0]))
def test_robot_velocity_kernel_equals_the_numpy_reference(n, case, seed, d):
    cl, ref = clusters(n)
    rng = np.random.default_rng(seed)
    C = ref.forward(robot_poses(rng, n, case))
    if d is not None:
        C[3 + n] = d
    dC = rng.normal(size=cl.size) * float(rng.choice([1e-3, 1.0, 1e3]))
    out = np.empty(cl.size)
    ok = KERNELS.robot_velocity_into(C, dC, out)
    expected = ref._robot_velocityn(C, dC)
    if d == 0.0:
        # undefined at d = 0: NaN, as the reference method gives
        assert not ok and np.isnan(out).all() and np.isnan(expected).all()
        return
    assert ok
    scale = float(np.max(np.abs(expected)))
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-13 * scale)


@needs_numba
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.sampled_from(SIZES), case=st.sampled_from(CASES), seed=st.integers(0, 2**32 - 1),
       d=st.sampled_from([None, 1.0, 1e-3, 1e-6, 1e-9, 1e-12, 1e-15, -1e-6, 1e-300, 0.0, 1e8]))
def test_condition_kernel_equals_the_numpy_reference(n, case, seed, d):
    # The kernel takes T T^T's extreme eigenvalues from the secular equation, the reference
    # an SVD of T (smallest singular value from det T): two algorithms, the same numbers, at
    # any distance from the singular set
    _, ref = clusters(n)
    C = ref.forward(robot_poses(np.random.default_rng(seed), n, case))
    if d is not None:
        C[3 + n] = d
    got = KERNELS.condition(C)
    expected = reference_condition(ref, C)
    if math.isinf(expected):
        assert got == math.inf
    else:
        assert got == pytest.approx(expected, rel=1e-12)
    if C[3 + n] == 0.0:
        assert got == math.inf


@pytest.mark.parametrize("n", [2, 3, 4, 7])
def test_structured_condition_equals_the_dense_svd_for_small_clusters(n):
    # the reference itself against the dense J^-1 (SVD of the N x N matrix), where the dense
    # SVD is accurate (kappa up to ~1e4, error eps * kappa)
    _, ref = clusters(n)
    rng = np.random.default_rng(100 + n)
    for _ in range(20):
        C = ref.forward(robot_poses(rng, n, "random"))
        C[3 + n] = float(rng.choice([C[3 + n], 0.05, -0.3]))
        dense = float(Cluster._conditionn(ref, C))
        assert float(ref._conditionn(C)) == pytest.approx(dense, rel=1e-10)
        if KERNELS is not None:
            assert KERNELS.condition(C) == pytest.approx(dense, rel=1e-10)


def test_secular_extreme_eigenvalues_equal_the_dense_eigenvalues():
    # diag(0, 1, n-1, n) + z z^T: its eigenvalues by LAPACK against the secular equation,
    # plain Python and compiled, including weights of zero at the poles n-1 and n
    rng = np.random.default_rng(7)
    functions = [planar_extreme_eigenvalues]
    if KERNELS is not None:
        functions.append(KERNELS.extreme_eigenvalues)
    for _ in range(200):
        n = int(rng.choice([2, 3, 5, 50, 1000]))
        w = 10.0 ** rng.uniform(-3, 3, 4)
        w[1] += n
        if n == 2:
            w[2] = 0.0
        w[2:] *= rng.random(2) < 0.8  # some weights zero
        z = np.sqrt(w)
        A = np.diag([0.0, 1.0, n - 1.0, float(n)]) + np.outer(z, z)
        eig = np.linalg.eigvalsh(A)
        for fn in functions:
            lam_max, lam_min = fn(float(w[0]), float(w[1]), float(w[2]), float(w[3]), n)
            assert lam_max == pytest.approx(eig[-1], rel=1e-13)
            assert lam_min == pytest.approx(eig[0], rel=1e-9)  # eigvalsh: eps * |A| absolute
            assert 0.0 < lam_min <= 1.0 and lam_max >= n


def test_secular_smallest_eigenvalue_is_exact_near_zero():
    # for a tiny pole weight w0 the smallest eigenvalue is w0 / (1 + sum_j w_j / delta_j) to
    # first order: the Newton iteration finds it to rounding, where a dense eigensolver
    # (absolute error eps * |A|) returns noise
    w1, w2, w3, n = 7.0, 2.0, 3.0, 10
    for w0 in (1e-10, 1e-20, 1e-40, 1e-200):
        _, lam_min = planar_extreme_eigenvalues(w0, w1, w2, w3, n)
        first_order = w0 / (1.0 + w1 + w2 / (n - 1) + w3 / n)
        assert lam_min == pytest.approx(first_order, rel=1e-9)


# ------------------------------------------------------------------ NaN, inf, d = 0
@needs_numba
@pytest.mark.parametrize("n", [2, 3, 50])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_kernels_flag_non_finite_input_anywhere(n, bad):
    cl, ref = clusters(n)
    rng = np.random.default_rng(n)
    R = robot_poses(rng, n, "random")
    C = ref.forward(R)
    dC = rng.normal(size=cl.size)
    out = np.empty(cl.size)
    for i in range(cl.size):
        Rb, Cb, dCb = R.copy(), C.copy(), dC.copy()
        Rb[i] = Cb[i] = dCb[i] = bad
        assert not KERNELS.forward_into(Rb, out), i
        assert not KERNELS.robot_velocity_into(Cb, dC, out), i
        assert not KERNELS.robot_velocity_into(C, dCb, out), i
        assert math.isnan(KERNELS.condition(Cb)), i


def raised(fn, *args) -> tuple[type, str]:
    with pytest.raises(ValueError) as info:
        fn(*args)
    return type(info.value), str(info.value)


@pytest.mark.parametrize("n", [2, 4, 1000])
def test_the_public_methods_keep_every_error_of_the_numpy_path(n):
    cl, ref = clusters(n)
    rng = np.random.default_rng(3)
    R = robot_poses(rng, n, "random")
    C = ref.forward(R)
    dC = rng.normal(size=cl.size)
    for i in (0, 2, 3 + n - 1, cl.size - 1):  # a position, thc/heading, a phi, the last
        for bad in (math.nan, math.inf):
            Rb, Cb, dCb = R.copy(), C.copy(), dC.copy()
            Rb[i] = Cb[i] = dCb[i] = bad
            for method, args in (("forward", (Rb,)), ("robot_velocity", (Cb, dC)),
                                 ("robot_velocity", (C, dCb)), ("condition", (Cb,))):
                got = raised(getattr(cl, method), *args)
                assert got == raised(getattr(ref, method), *args)
                assert "expected finite values" in got[1]
    # d = 0: J^-1 dC is undefined (raises), the monitor says inf
    C0 = C.copy()
    C0[3 + n] = 0.0
    with pytest.raises(SingularConfigurationError, match="J\\^-1 dC is undefined"):
        cl.robot_velocity(C0, dC)
    with pytest.raises(SingularConfigurationError, match="J\\^-1 dC is undefined"):
        ref.robot_velocity(C0, dC)
    assert cl.condition(C0) == ref.condition(C0) == math.inf
    # robot 1 at the centroid: KIN is defined (atan2(0, 0) = 0), d = 0
    R0 = R.copy()
    R0[0:2] = (R0[0::3].sum() - R0[0], R0[1::3].sum() - R0[1])
    R0[0:2] /= n - 1
    np.testing.assert_allclose(cl.forward(R0), ref.forward(R0), atol=1e-12)
    # wrong shapes and types still name the argument
    with pytest.raises(ValueError, match="R"):
        cl.forward(np.zeros(cl.size + 1))
    with pytest.raises(ValueError, match="dC"):
        cl.robot_velocity(C, np.zeros(cl.size + 1))


# ------------------------------------------------------------------ the public API
@needs_numba
@pytest.mark.parametrize("n", SIZES)
def test_the_public_api_returns_the_compiled_results(n):
    cl = cs.cluster("planar", n=n)
    _, ref = clusters(n)
    assert cl.backend == "numba" and ref.backend == "numpy"
    rng = np.random.default_rng(n + 1)
    R = robot_poses(rng, n, "random")
    out = np.empty(cl.size)
    KERNELS.forward_into(R, out)
    C = cl.forward(R)
    assert np.array_equal(C, out)
    assert_same_cluster_vector(C, ref.forward(R), cl)
    dC = rng.normal(size=cl.size)
    KERNELS.robot_velocity_into(C, dC, out)
    assert np.array_equal(cl.robot_velocity(C, dC), out)
    # the controller's J^-1 operator applies it
    assert np.array_equal(InverseJacobianAt(cl, C) @ dC, out)
    Ji, kappa = ExactInverse(dense_limit=0).evaluate(cl, C)
    assert isinstance(Ji, InverseJacobianAt) and np.array_equal(Ji @ dC, out)
    assert kappa == KERNELS.condition(C) == cl.condition(C)
    assert isinstance(cl.condition(C), float)
    np.testing.assert_allclose(cl.robot_velocity(C, dC), ref.robot_velocity(C, dC),
                               rtol=1e-12, atol=1e-12 * float(np.abs(out).max()))
    assert cl.condition(C) == pytest.approx(ref.condition(C), rel=1e-12)


@pytest.fixture
def numpy_calls(monkeypatch):
    """Counts the calls of the numpy reference methods (which still run and return)."""
    calls = {"_forwardn": 0, "_robot_velocityn": 0, "_conditionn": 0}
    for name in calls:
        method = getattr(PlanarCluster, name)

        def counted(self, *args, _method=method, _name=name):
            calls[_name] += 1
            return _method(self, *args)

        monkeypatch.setattr(PlanarCluster, name, counted)
    return calls


@needs_numba
@pytest.mark.parametrize("n", [2, 1000])
def test_one_configuration_never_reaches_the_numpy_methods(n, numpy_calls):
    cl = PlanarCluster(n)
    rng = np.random.default_rng(4)
    R = robot_poses(rng, n, "random")
    # numba kernels loaded from numba's cache return float64 arrays whose dtype is equal to,
    # not the same object as, numpy's singleton: those take the compiled path too
    odd = np.zeros(cl.size, dtype=pickle.loads(pickle.dumps(np.dtype(np.float64))))
    assert odd.dtype is not np.dtype(np.float64)
    odd[:] = R
    C = cl.forward(R)
    assert np.array_equal(cl.forward(odd), C)
    dC = rng.normal(size=cl.size)
    v = cl.robot_velocity(C, dC)
    odd[:] = dC
    assert np.array_equal(cl.robot_velocity(C, odd), v)
    kappa = cl.condition(C)
    InverseJacobianAt(cl, C) @ dC
    assert numpy_calls == {"_forwardn": 0, "_robot_velocityn": 0, "_conditionn": 0}
    # a batch goes to them
    ref = PlanarCluster(n, backend="numpy")
    assert np.array_equal(cl.forward(R[None]), ref.forward(R[None]))
    assert cl.condition(C[None])[0] == pytest.approx(kappa, rel=1e-12)
    assert numpy_calls["_forwardn"] == 2 and numpy_calls["_conditionn"] == 1


@pytest.mark.parametrize("n", [3, 50])
def test_batches_lists_views_and_the_compass_convention_take_the_numpy_path(n):
    cl, ref = clusters(n)
    rng = np.random.default_rng(9)
    Rb = np.stack([robot_poses(rng, n, "random") for _ in range(4)])
    Cb = ref.forward(Rb)
    dCb = rng.normal(size=Cb.shape)
    # batches: exactly the reference
    assert np.array_equal(cl.forward(Rb), ref.forward(Rb))
    assert np.array_equal(cl.robot_velocity(Cb, dCb), ref.robot_velocity(Cb, dCb))
    assert np.array_equal(cl.condition(Cb), ref.condition(Cb))
    # a list and a strided view: the reference too
    assert np.array_equal(cl.forward(Rb[0].tolist()), ref.forward(Rb[0]))
    view = np.repeat(Rb[1], 2)[::2]
    assert not view.flags.c_contiguous
    assert np.array_equal(cl.forward(view), ref.forward(view))
    # the compass convention: never the ENU kernels
    compass = cl.with_convention("compass")
    assert compass.backend == "numpy"
    ref_compass = ref.with_convention("compass")
    C = compass.forward(Rb[2])
    assert np.array_equal(C, ref_compass.forward(Rb[2]))
    assert np.array_equal(compass.robot_velocity(C, dCb[0]), ref_compass.robot_velocity(C, dCb[0]))
    assert compass.condition(C) == ref_compass.condition(C)


def test_backend_choice(monkeypatch):
    with pytest.raises(ValueError, match="backend: expected one of"):
        PlanarCluster(3, backend="fortran")
    assert PlanarCluster(3, backend="numpy").backend == "numpy"
    # CLUSTERSPACE_JIT=0: "auto" is the numpy path, "numba" an error
    monkeypatch.setenv("CLUSTERSPACE_JIT", "0")
    monkeypatch.setattr(planar, "_PLANAR_KERNELS", [])
    assert planar_kernels() is None
    cl = PlanarCluster(5)
    assert cl.backend == "numpy"
    with pytest.raises(ValueError, match="backend: 'numba' needs numba"):
        PlanarCluster(5, backend="numba")
    _, ref = clusters(5)
    rng = np.random.default_rng(1)
    R = robot_poses(rng, 5, "random")
    C = ref.forward(R)
    dC = rng.normal(size=15)
    assert np.array_equal(cl.forward(R), ref.forward(R))
    assert np.array_equal(cl.robot_velocity(C, dC), ref.robot_velocity(C, dC))
    assert cl.condition(C) == ref.condition(C)


def test_plain_python_kernels_equal_the_compiled_ones():
    # the kernels are plain Python first (readable, testable without numba); compiled they
    # give the same numbers
    cl, ref = clusters(7)
    rng = np.random.default_rng(2)
    R = robot_poses(rng, 7, "thc near +pi")
    C = ref.forward(R)
    dC = rng.normal(size=cl.size)
    a, b = np.empty(cl.size), np.empty(cl.size)
    assert planar_forward_into(R, a)
    assert_same_cluster_vector(a, ref.forward(R), cl)
    assert planar_robot_velocity_into(C, dC, b)
    np.testing.assert_allclose(b, ref._robot_velocityn(C, dC), rtol=1e-12, atol=1e-13)
    assert planar_condition(C) == pytest.approx(ref.condition(C), rel=1e-12)
    if KERNELS is not None:
        a2, b2 = np.empty(cl.size), np.empty(cl.size)
        KERNELS.forward_into(R, a2)
        KERNELS.robot_velocity_into(C, dC, b2)
        np.testing.assert_allclose(a2, a, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(b2, b, rtol=1e-15, atol=1e-15)
        assert KERNELS.condition(C) == pytest.approx(planar_condition(C), rel=1e-15)
