"""Kinematics of every built-in: round trips, Jacobians against finite differences, inverse
Jacobians, equivariance, batching, conventions, singular configurations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import clusterspace as cs
from clusterspace.base import SingularConfigurationError
from kinematics_helpers import FIXED, angle_diff, cluster_pose, numjac, robot_poses

ALL = (*FIXED, "planar")


def get(name: str, n: int = 5):
    return cs.cluster(name, n=n) if name == "planar" else cs.cluster(name)


def random_pose(cl, rng):
    """Random non-singular robot poses for cluster ``cl``."""
    while True:
        R = rng.uniform(-20, 20, cl.size)
        R[cl.robot_angle_mask] = rng.uniform(-np.pi, np.pi, cl.n)
        try:
            if cl.condition(cl.forward(R)) < 1e4:
                return R
        except SingularConfigurationError:
            continue


def tol(x):
    return 1e-9 * (1 + np.abs(x))


# ------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", FIXED)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_inverse_then_forward_is_identity(name, data):
    cl = cs.cluster(name)
    C = data.draw(cluster_pose(name))
    assume(cl.condition(C) < 1e6)
    C2 = cl.forward(cl.inverse(C))
    assert np.all(np.abs(angle_diff(C2, C, cl.angle_mask)) <= tol(C))


@pytest.mark.parametrize("name", ALL)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_forward_then_inverse_is_identity(name, data):
    n = data.draw(st.integers(2, 7)) if name == "planar" else None
    cl = cs.cluster(name, n=n) if n else cs.cluster(name)
    R = data.draw(robot_poses(cl.n))
    try:
        C = cl.forward(R)
        assume(cl.condition(C) < 1e6)
    except SingularConfigurationError:
        assume(False)
    R2 = cl.inverse(C)
    assert np.all(np.abs(angle_diff(R2, R, cl.robot_angle_mask)) <= tol(R))


# ------------------------------------------------------------------------- Jacobians
@pytest.mark.parametrize("name", ALL)
def test_jacobian_matches_central_differences(name):
    cl = get(name)
    rng = np.random.default_rng(1)
    for _ in range(20):
        R = random_pose(cl, rng)
        J = cl.jacobian(R)
        Jn = numjac(cl.forward, R, cl.angle_mask)
        np.testing.assert_allclose(J, Jn, atol=1e-6 * (1 + np.abs(J).max()), rtol=1e-5)


@pytest.mark.parametrize("name", ALL)
def test_inverse_jacobian_matches_central_differences(name):
    cl = get(name)
    rng = np.random.default_rng(2)
    for _ in range(20):
        C = cl.forward(random_pose(cl, rng))
        Ji = cl.inverse_jacobian(C)
        Jin = numjac(cl.inverse, C, cl.robot_angle_mask)
        np.testing.assert_allclose(Ji, Jin, atol=1e-6 * (1 + np.abs(Ji).max()), rtol=1e-5)


@pytest.mark.parametrize("name", ALL)
@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_jacobian_times_inverse_jacobian_is_identity(name, data):
    cl = get(name, n=4)
    R = data.draw(robot_poses(cl.n))
    try:
        C = cl.forward(R)
        assume(cl.condition(C) < 1e5)
    except SingularConfigurationError:
        assume(False)
    product = cl.jacobian(R) @ cl.inverse_jacobian(C)
    np.testing.assert_allclose(product, np.eye(cl.size), atol=1e-8)


@pytest.mark.parametrize("name", ALL)
def test_velocity_maps_agree_with_matrices(name):
    cl = get(name, n=6)
    rng = np.random.default_rng(3)
    R = np.stack([random_pose(cl, rng) for _ in range(8)])
    C = cl.forward(R)
    dR = rng.normal(size=R.shape)
    dC = rng.normal(size=C.shape)
    np.testing.assert_allclose(
        cl.cluster_velocity(R, dR), np.einsum("...ij,...j", cl.jacobian(R), dR), atol=1e-9
    )
    np.testing.assert_allclose(
        cl.robot_velocity(C, dC), np.einsum("...ij,...j", cl.inverse_jacobian(C), dC), atol=1e-9
    )
    # and the scalar path gives the same numbers as the batched one
    np.testing.assert_allclose(cl.robot_velocity(C[0], dC[0]), cl.robot_velocity(C, dC)[0],
                               atol=1e-12)


# ------------------------------------------------------------------------- equivariance
@pytest.mark.parametrize("name", ALL)
def test_translation_changes_only_cluster_position(name):
    cl = get(name)
    rng = np.random.default_rng(4)
    pos = [i for i, k in enumerate(cl.kinds) if k == "position"]
    for _ in range(10):
        R = random_pose(cl, rng)
        shift = rng.uniform(-30, 30, 2)
        R2 = R.copy()
        R2[0::3] += shift[0]
        R2[1::3] += shift[1]
        d = angle_diff(cl.forward(R2), cl.forward(R), cl.angle_mask)
        np.testing.assert_allclose(d[pos], shift, atol=1e-9)
        np.testing.assert_allclose(np.delete(d, pos), 0, atol=1e-9)


@pytest.mark.parametrize("name", ALL)
def test_rotation_about_centroid_changes_only_cluster_orientation(name):
    cl = get(name)
    rng = np.random.default_rng(5)
    io = cl.kinds.index("orientation")
    for _ in range(10):
        R = random_pose(cl, rng)
        a = rng.uniform(-np.pi, np.pi)
        xy = R.reshape(-1, 3)[:, :2]
        c = xy.mean(axis=0)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        R2 = R.reshape(-1, 3).copy()
        R2[:, :2] = (xy - c) @ rot.T + c
        R2[:, 2] += a  # the robots turn with the cluster
        d = angle_diff(cl.forward(R2.ravel()), cl.forward(R), cl.angle_mask)
        assert abs(cs.wrap_angle(d[io] - a)) < 1e-9
        np.testing.assert_allclose(np.delete(d, io), 0, atol=1e-9)


# ------------------------------------------------------------------------- batches
@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("shape", [(), (1,), (7,), (2, 3)])
def test_batch_shapes(name, shape):
    cl = get(name)
    rng = np.random.default_rng(6)
    count = int(np.prod(shape))
    flat = np.stack([random_pose(cl, rng) for _ in range(max(count, 1))])
    R = flat[0] if shape == () else flat.reshape(*shape, cl.size)
    C = cl.forward(R)
    assert C.shape == R.shape
    assert cl.inverse(C).shape == R.shape
    assert cl.jacobian(R).shape == (*shape, cl.size, cl.size)
    assert cl.inverse_jacobian(C).shape == (*shape, cl.size, cl.size)
    assert cl.cluster_velocity(R, R).shape == R.shape
    assert cl.robot_velocity(C, C).shape == R.shape
    assert np.shape(cl.condition(C)) == shape
    # every batch entry equals the single-configuration result
    for idx in np.ndindex(shape):
        np.testing.assert_allclose(cl.forward(R[idx]), C[idx], atol=1e-12)
        np.testing.assert_allclose(cl.inverse_jacobian(C[idx]), cl.inverse_jacobian(C)[idx],
                                   atol=1e-12)


def test_broadcasting_velocity_over_one_pose():
    cl = cs.cluster("triangle3")
    C = cl.forward(random_pose(cl, np.random.default_rng(7)))
    dC = np.random.default_rng(8).normal(size=(5, 9))
    out = cl.robot_velocity(C, dC)
    assert out.shape == (5, 9)
    np.testing.assert_allclose(out[3], cl.robot_velocity(C, dC[3]), atol=1e-12)


# ------------------------------------------------------------------------- triangle3
def paper_triangle3_inverse(C):
    """The paper's printed (approximate) 3-robot inverse, typos fixed, in compass terms."""
    xc, yc, thc, _, _, _, p, q, beta = C
    r = math.sqrt((q + p * math.cos(beta)) ** 2 + (p * math.sin(beta)) ** 2)
    x1, y1 = xc + r / 3 * math.sin(thc), yc + r / 3 * math.cos(thc)
    x2, y2 = x1 - p * math.sin(beta / 2 + thc), y1 - p * math.cos(beta / 2 + thc)
    x3, y3 = x1 + q * math.sin(beta / 2 - thc), y1 - q * math.cos(beta / 2 - thc)
    return np.array([[x1, y1], [x2, y2], [x3, y3]])


@pytest.mark.parametrize("p,q,beta_deg", [(10, 5, 60), (10, 5, 90), (12, 3, 150), (4, 9, -45)])
def test_triangle3_is_exact_for_unequal_sides(p, q, beta_deg):
    cl = cs.cluster("triangle3")
    beta = math.radians(beta_deg)
    C = np.array([3.0, -2.0, 0.7, 0, 0, 0, p, q, beta])
    xy = cl.inverse(C).reshape(3, 3)[:, :2]
    u2, u3 = xy[1] - xy[0], xy[2] - xy[0]
    assert np.linalg.norm(u2) == pytest.approx(p, abs=1e-12)
    assert np.linalg.norm(u3) == pytest.approx(q, abs=1e-12)
    signed = math.atan2(u2[0] * u3[1] - u2[1] * u3[0], u2 @ u3)
    assert signed == pytest.approx(beta, abs=1e-12)
    np.testing.assert_allclose(xy.mean(axis=0), [3.0, -2.0], atol=1e-12)
    c = xy.mean(axis=0)
    assert math.atan2(*(xy[0] - c)[::-1]) == pytest.approx(0.7, abs=1e-12)


def test_paper_triangle3_inverse_misplaces_robots_when_sides_differ():
    # Why triangle3 exists: the printed approximation is metres off for p != q.
    cl = cs.cluster("triangle3", convention="compass")
    C = np.array([0.0, 0.0, 0.3, 0, 0, 0, 10.0, 5.0, math.radians(90)])
    # The paper's unsigned beta puts robot 3 counter-clockwise of robot 2 (seen from robot 1):
    # a positive ENU beta, which is negative in the compass convention.
    mirror = C * np.r_[np.ones(8), -1]
    exact = cl.inverse(mirror).reshape(3, 3)[:, :2]
    approx = paper_triangle3_inverse(C)
    err = np.linalg.norm(exact - approx, axis=1).max()
    assert err > 2.0
    # and it is right when p = q (the paper: "adequate performance when p ~ q")
    C[7] = mirror[7] = 10.0
    np.testing.assert_allclose(cl.inverse(mirror).reshape(3, 3)[:, :2],
                               paper_triangle3_inverse(C), atol=1e-9)


def test_triangle3_tells_a_triangle_from_its_mirror_image():
    cl = cs.cluster("triangle3")
    R = np.array([5.0, 0, 0, -2, 3, 0, -3, -4, 0])
    mirror = R.copy()
    mirror[1::3] *= -1  # reflect in the x axis
    C, Cm = cl.forward(R), cl.forward(mirror)
    i = cl.index("beta")
    assert C[i] == pytest.approx(-Cm[i])
    assert abs(C[i]) > 0.1
    np.testing.assert_allclose(C[[6, 7]], Cm[[6, 7]])  # same side lengths
    np.testing.assert_allclose(cl.inverse(Cm)[[0, 1, 3, 4, 6, 7]], mirror[[0, 1, 3, 4, 6, 7]],
                               atol=1e-12)


def test_triangle3_condition_numbers_along_the_line_singularity():
    cl = cs.cluster("triangle3")
    cond = [cl.condition([0, 0, 0, 0, 0, 0, 10, 10, math.radians(b)]) for b in (90, 179)]
    assert 15 < cond[0] < 20
    assert cond[1] > 1e3
    assert cl.condition([0, 0, 0, 0, 0, 0, 12, 6, math.radians(179.9)]) < 50


def test_triangle3_skew_shares_the_lead_angle_with_triangle3():
    t, s = cs.cluster("triangle3"), cs.cluster("triangle3_skew")
    rng = np.random.default_rng(9)
    for _ in range(20):
        R = random_pose(s, rng)
        assert s.forward(R)[7] == pytest.approx(t.forward(R)[8], abs=1e-12)
        # xi = 0 exactly for isosceles triangles
    C = t.forward(t.inverse([0, 0, 0.4, 0, 0, 0, 7, 7, 1.1]))
    R = t.inverse(C)
    assert s.forward(R)[8] == pytest.approx(0, abs=1e-12)


def test_cross4_shape_variables_have_their_geometric_meaning():
    cl = cs.cluster("cross4")
    # a plus sign: height bar along y from (0,-3) to (0,5), width bar along x at y = 2
    R = np.array([0, 5, 0, 4, 2, 0, 0, -3, 0, -2, 2, 0], float)
    C = dict(zip(cl.cluster_vars, cl.forward(R), strict=True))
    assert C["o"] == pytest.approx(8)
    assert C["p"] == pytest.approx(6)
    assert C["beta"] == pytest.approx(-math.pi / 2)  # from north-pointing bar to east-pointing
    assert C["q"] == pytest.approx(1)  # crossing at y = 2, height bar's middle at y = 1
    assert C["r"] == pytest.approx(-1)  # crossing at x = 0, width bar's middle at x = 1 (to r2)
    assert C["thc"] == pytest.approx(math.pi / 2)


# ------------------------------------------------------------------------- line2 and the paper
def test_line2_matches_the_paper_appendix_matrices():
    """J and J^-1 equal the paper's printed matrices after convention and ordering change."""
    cl = cs.cluster("line2", convention="compass")
    rng = np.random.default_rng(10)
    # paper order: R = [x1 x2 y1 y2 th1 th2], C = [xc yc d thc phi1 phi2]
    r_perm = [0, 3, 1, 4, 2, 5]
    c_perm = [0, 1, 5, 2, 3, 4]
    for _ in range(10):
        R = rng.uniform(-10, 10, 6)
        x1, y1, x2, y2 = R[0], R[1], R[3], R[4]
        A = 2 * math.hypot(x1 - x2, y1 - y2)
        B = (x1 - x2) ** 2 + (y1 - y2) ** 2
        J_paper = np.array([
            [1 / 2, 1 / 2, 0, 0, 0, 0],
            [0, 0, 1 / 2, 1 / 2, 0, 0],
            [(x1 - x2) / A, (-x1 + x2) / A, (y1 - y2) / A, (-y1 + y2) / A, 0, 0],
            [(y1 - y2) / B, (-y1 + y2) / B, (-x1 + x2) / B, (x1 - x2) / B, 0, 0],
            [(-y1 + y2) / B, (y1 - y2) / B, (x1 - x2) / B, (-x1 + x2) / B, 1, 0],
            [(-y1 + y2) / B, (y1 - y2) / B, (x1 - x2) / B, (-x1 + x2) / B, 0, 1],
        ])
        J = cl.jacobian(R)[np.ix_(c_perm, r_perm)]
        np.testing.assert_allclose(J, J_paper, atol=1e-12)
        C = cl.forward(R)
        d, thc = C[5], C[2]
        # the paper's heading convention: thc = atan2(x1 - x2, y1 - y2)
        assert thc == pytest.approx(math.atan2(x1 - x2, y1 - y2))
        s, c = math.sin(thc), math.cos(thc)
        Ji_paper = np.array([
            [1, 0, s, d * c, 0, 0],
            [1, 0, -s, -d * c, 0, 0],
            [0, 1, c, -d * s, 0, 0],
            [0, 1, -c, d * s, 0, 0],
            [0, 0, 0, 1, 1, 0],
            [0, 0, 0, 1, 0, 1],
        ])
        Ji = cl.inverse_jacobian(C)[np.ix_(r_perm, c_perm)]
        np.testing.assert_allclose(Ji, Ji_paper, atol=1e-12)


def test_planar_with_two_robots_is_line2():
    a, b = cs.cluster("planar", n=2), cs.cluster("line2")
    assert a.cluster_vars == b.cluster_vars and a.kinds == b.kinds
    rng = np.random.default_rng(11)
    R = rng.uniform(-10, 10, (20, 6))
    np.testing.assert_allclose(a.forward(R), b.forward(R), atol=1e-12)
    C = b.forward(R)
    np.testing.assert_allclose(a.inverse_jacobian(C), b.inverse_jacobian(C), atol=1e-12)


def test_planar_scales_to_a_thousand_robots_without_dense_matrices():
    cl = cs.cluster("planar", n=1000)
    rng = np.random.default_rng(12)
    R = rng.uniform(-500, 500, cl.size)
    R[2::3] = rng.uniform(-np.pi, np.pi, 1000)
    C = cl.forward(R)
    dC = rng.normal(size=cl.size)
    dR = cl.robot_velocity(C, dC)
    # consistency without forming J: J (J^-1 dC) = dC
    np.testing.assert_allclose(cl.cluster_velocity(cl.inverse(C), dR), dC, atol=1e-8)
    np.testing.assert_allclose(cl.inverse(C)[:30], R[:30], atol=1e-9)


# ------------------------------------------------------------------------- conventions
@pytest.mark.parametrize("name", FIXED)
def test_compass_convention_is_a_consistent_change_of_variables(name):
    enu, comp = cs.cluster(name), cs.cluster(name, convention="compass")
    rng = np.random.default_rng(13)
    R = random_pose(enu, rng)
    Rc = R.copy()
    Rc[enu.robot_angle_mask] = cs.yaw_to_compass(R[enu.robot_angle_mask])
    C, Cc = enu.forward(R), comp.forward(Rc)
    for v, a, b in zip(enu.cluster_variables, C, Cc, strict=True):
        expect = {"heading": cs.yaw_to_compass(a), "negate": cs.wrap_angle(-a), "same": a}
        assert cs.wrap_angle(b - expect[v.compass]) == pytest.approx(0, abs=1e-12), v.name
    np.testing.assert_allclose(
        angle_diff(comp.inverse(Cc), Rc, enu.robot_angle_mask), 0, atol=1e-9)
    np.testing.assert_allclose(comp.jacobian(Rc) @ comp.inverse_jacobian(Cc), np.eye(enu.size),
                               atol=1e-9)
    assert comp.condition(Cc) == pytest.approx(enu.condition(C))


# ------------------------------------------------------------------------- singularities
@pytest.mark.parametrize(
    "name,C",
    [
        ("triangle3", [0, 0, 0, 0, 0, 0, 10, 10, math.pi]),  # robot 1 at the centroid
        ("triangle3_skew", [0, 0, 0, 0, 0, 0, 5, 0.0, 0.0]),  # flat: sin(beta) = 0
    ],
)
def test_where_inverse_jacobian_is_undefined_it_raises_instead_of_returning_nan(name, C):
    cl = cs.cluster(name)
    assert cl.condition(C) == math.inf
    with pytest.raises(SingularConfigurationError):
        cl.inverse_jacobian(C)
    with pytest.raises(SingularConfigurationError):
        cl.robot_velocity(C, np.ones(cl.size))
    # batched: the failing entry is named, a good entry beside it does not hide it
    good = cl.forward(random_pose(cl, np.random.default_rng(14)))
    with pytest.raises(SingularConfigurationError) as err:
        cl.inverse_jacobian(np.stack([good, C]))
    assert err.value.indices == [(1,)]
    cond = cl.condition(np.stack([good, C]))
    assert np.isfinite(cond[0]) and cond[1] == math.inf


@pytest.mark.parametrize(
    "name,C",
    [
        ("line2", [0, 0, 0, 0, 0, 0.0]),  # robots coincide
        ("triangle3", [0, 0, 0, 0, 0, 0, 0.0, 10, 1.0]),  # robots 1 and 2 coincide
        ("cross4", [0, 0, 0, 0, 0, 0, 0, 0, 6, 0, 0, 1.0]),  # robots 1 and 3 coincide
        ("cross4", [0, 0, 0, 0, 0, 0, 0, 8, 6, 0, 0, 0.0]),  # parallel bars never cross
    ],
)
def test_where_inverse_jacobian_loses_rank_condition_reports_it(name, C):
    # J^-1 exists here (INVKIN is smooth) but cannot be inverted: condition says so, and the
    # forward Jacobian at that pose raises rather than return inf.
    cl = cs.cluster(name)
    assert cl.condition(C) == math.inf
    Ji = cl.inverse_jacobian(C)
    assert np.isfinite(Ji).all() and np.linalg.matrix_rank(Ji) < cl.size
    with pytest.raises(SingularConfigurationError):
        cl.jacobian(cl.inverse(C))


def test_coincident_robots_raise_in_the_jacobian():
    cl = cs.cluster("line2")
    with pytest.raises(SingularConfigurationError, match="singular"):
        cl.jacobian([1, 1, 0, 1, 1, 0])
    with pytest.raises(SingularConfigurationError):
        cl.jacobian(np.array([[1, 1, 0, 1, 1, 0], [0, 0, 0, 1, 0, 0]]))
    with pytest.raises(SingularConfigurationError):
        cs.cluster("planar", n=4).robot_velocity(np.r_[0, 0, 0, 0, 0, 0, 0, 0.0, 1, 2, 3, 4],
                                                 np.ones(12))


# ------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "value,match",
    [
        (np.zeros(5), r"R: expected shape \(\.\.\., 6\), got \(5,\)"),
        (np.zeros((2, 7)), r"R: expected shape \(\.\.\., 6\)"),
        (3.0, r"R: expected shape"),
        ([1, 2, np.nan, 4, 5, 6], r"R: expected finite values, got nan at index \(2,\)"),
        ([1, 2, 3, np.inf, 5, 6], r"R: expected finite values, got inf"),
        (["a"] * 6, r"R: expected an array of numbers"),
    ],
)
def test_bad_robot_vectors_are_rejected_with_the_name(value, match):
    with pytest.raises(ValueError, match=match):
        cs.cluster("line2").forward(value)


def test_bad_cluster_vectors_and_names():
    cl = cs.cluster("triangle3")
    with pytest.raises(ValueError, match=r"C: expected shape \(\.\.\., 9\)"):
        cl.inverse(np.zeros(6))
    with pytest.raises(ValueError, match="dC: expected finite"):
        cl.robot_velocity(np.ones(9), [np.nan] * 9)
    with pytest.raises(ValueError, match="unknown cluster 'square4'; expected one of"):
        cs.cluster("square4")
    with pytest.raises(ValueError, match="planar: expected the parameter n"):
        cs.cluster("planar")
    with pytest.raises(ValueError, match="n: expected an integer number of robots >= 2"):
        cs.cluster("planar", n=1)
    with pytest.raises(ValueError, match="takes no parameters"):
        cs.cluster("line2", n=3)
    with pytest.raises(ValueError, match="convention: expected one of"):
        cs.cluster("line2", convention="ned")
    with pytest.raises(ValueError, match="unknown cluster variable 'z'"):
        cl.index("z")


@pytest.mark.parametrize("n", [2, 3, 4, 7, 20, 100, 300])
def test_planar_structured_condition_equals_the_dense_svd(n):
    # The O(n) monitor must be exact: compare it with the dense J^-1's SVD (the reference),
    # on random formations and on formations closing in on the singular set d -> 0.
    from clusterspace.kinematics.cluster import Cluster

    cl = cs.cluster("planar", n=n)
    rng = np.random.default_rng(n)
    R = rng.normal(scale=4.0, size=(6, 3 * n))
    C = cl.forward(R)
    # d, robot 1 towards the centroid (down to kappa ~ 1e8: beyond that the dense SVD's own
    # error, eps * kappa, passes 1e-6)
    near = np.repeat(C[:1], 3, axis=0)
    near[:, 3 + n] = [1e-1, 1e-3, 1e-5]
    C = np.concatenate([C, near])
    fast = cl.condition(C)
    dense = Cluster._conditionn(cl, C)
    assert np.all(np.isfinite(fast))
    np.testing.assert_allclose(fast, dense, rtol=1e-6)
    closer = C[0].copy()
    closer[3 + n] = 1e-9
    assert 1e8 < cl.condition(closer) < math.inf  # the monitor sees the singularity coming
    at = C[0].copy()
    at[3 + n] = 0.0
    assert cl.condition(at) == math.inf
