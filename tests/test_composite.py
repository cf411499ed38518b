"""Composite clusters (clusters of clusters, ``cs.compose``): variables and DOF accounting,
exact KIN/INVKIN round trips (mirrored sub-triangles included), J and J^-1 against central
finite differences, rigid rotation of the whole, the compiled one-configuration path against
the numpy reference, the registry and scenario entry points, and the bundled ``triangles-12``
scenario's convergence. Also the ``planar`` one-configuration inverse against its reference."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import clusterspace as cs
from clusterspace.base import SingularConfigurationError
from clusterspace.kinematics import KINDS
from clusterspace.kinematics.composite import ROBOT, CompositeCluster
from clusterspace.kinematics.planar import PlanarCluster
from kinematics_helpers import angle_diff, numjac

SRC = Path(__file__).resolve().parents[1] / "src"

# trees: nested (clusterbuilder's ((2,2),(2,2),(2,2))), 4 triangles, hub-and-spoke (three
# spokes around a hub, the hub last so that part 1 is off the centroid), mixed depths, and
# every leaf kind the compiled path knows
TREES = {
    "pairs-of-pairs": ((2, 2), (2, 2), (2, 2)),
    "four-triangles": (3, 3, 3, 3),
    "hub-and-spoke": ("line2", "line2", "line2", 3),
    "mixed-depth": (1, (3, (1, 2)), 5, (1, 1)),
    "every-leaf": ("line3", "triangle3_skew", "cross4", 1, 4),
}


def make(name: str) -> CompositeCluster:
    return cs.compose(*TREES[name])


def random_poses(cl, rng, spread=12.0):
    """Robot poses of a composite, parts apart from one another (non-singular, generic)."""
    R = np.empty(cl.size)
    R[0::3] = rng.normal(0.0, spread, cl.n)
    R[1::3] = rng.normal(0.0, spread, cl.n)
    R[2::3] = rng.uniform(-math.pi, math.pi, cl.n)
    return R


def well_conditioned(cl, rng, limit=1e4):
    """Random robot poses at which J^-1 has condition below ``limit``."""
    for _ in range(100):
        R = random_poses(cl, rng)
        if cl.condition(cl.forward(R)) < limit:
            return R
    raise AssertionError("no well-conditioned configuration found")


# ------------------------------------------------------------------ variables and DOF
@pytest.mark.parametrize("name", sorted(TREES))
def test_dof_accounting_matches_the_general_row_of_table_i(name):
    cl = make(name)
    counts = {k: sum(1 for v in cl.cluster_variables if v.kind == k) for k in KINDS}
    # Eq. 4-5 for n planar robots: position 2, orientation 1, relative n, shape 2(n-1) - 1
    assert counts == {"position": 2, "orientation": 1, "relative": cl.n, "shape": 2 * cl.n - 3}
    assert all(a == b for a, b in cl.dof_accounting().values())
    assert cl.size == 3 * cl.n == len(set(cl.cluster_vars))


def test_variables_name_the_parts_and_their_frames():
    cl = cs.compose(3, 3, names=("left", "right"))
    assert cl.cluster_vars[:6] == ("xc", "yc", "thc", "psi1", "psi2", "d")
    assert cl.cluster_vars[6:] == tuple(f"{p}_{v}" for p in ("left", "right")
                                        for v in ("phi1", "phi2", "phi3", "p", "q", "beta"))
    # a single robot's orientation in the whole is a relative variable, a part's is shape
    mixed = cs.compose(1, 3)
    assert mixed.kinds[3:5] == ("relative", "shape")


def test_info_prints_the_composite_dof_accounting():
    out = subprocess.run([sys.executable, "-m", "clusterspace", "info", "composite", "--parts",
                          "[[2, 2], [2, 2], [2, 2]]"], capture_output=True, text=True,
                         env={"PYTHONPATH": str(SRC)})
    assert out.returncode == 0, out.stderr
    assert "total 36 = n*m = 12*3" in out.stdout
    assert "shape       21 here, 21 by Eq. 4-5" in out.stdout
    assert "DIFFERS" not in out.stdout
    assert "s3_s2_d" in out.stdout


# ------------------------------------------------------------------ exactness
@pytest.mark.parametrize("name", sorted(TREES))
def test_invkin_of_kin_round_trips(name):
    cl = make(name)
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = random_poses(cl, rng)
        C = cl.forward(R)
        np.testing.assert_allclose(angle_diff(cl.inverse(C), R, cl.robot_angle_mask), 0,
                                   atol=1e-9)
        np.testing.assert_allclose(angle_diff(cl.forward(cl.inverse(C)), C, cl.angle_mask), 0,
                                   atol=1e-9)


def test_mirrored_sub_triangles_round_trip():
    cl = make("four-triangles")
    betas = [cl.index(f"s{k}_beta") for k in range(1, 5)]
    rng = np.random.default_rng(2)
    mirrored = 0
    for _ in range(200):
        R = random_poses(cl, rng)
        C = cl.forward(R)
        mirrored += int(np.sum(C[betas] < 0))
        np.testing.assert_allclose(angle_diff(cl.inverse(C), R, cl.robot_angle_mask), 0,
                                   atol=1e-9)
    assert 200 < mirrored < 600  # about half of the 800 sub-triangles are mirrored
    # and from the cluster side: a mirrored triangle is the mirror image, robot for robot
    C = cl.vector({"d": 10.0, "u2": 0.0, "v2": 10.0, "u3": -10.0, "v3": 0.0,
                   **{f"s{k}_{v}": x for k in range(1, 5) for v, x in
                      (("p", 3.0), ("q", 4.0), ("beta", 1.0))}})
    C_m = C.copy()
    C_m[cl.index("s2_beta")] = -1.0
    R, R_m = cl.inverse(C).reshape(-1, 3), cl.inverse(C_m).reshape(-1, 3)
    np.testing.assert_allclose(R_m[:3], R[:3], atol=1e-12)  # other triangles unchanged
    np.testing.assert_allclose(R_m[6:], R[6:], atol=1e-12)
    assert not np.allclose(R_m[3:6, :2], R[3:6, :2])
    np.testing.assert_allclose(cl.forward(R_m.ravel())[cl.index("s2_beta")], -1.0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(TREES))
def test_jacobians_match_central_finite_differences(name):
    cl = make(name)
    rng = np.random.default_rng(3)
    for _ in range(3):
        R = well_conditioned(cl, rng)
        C = cl.forward(R)
        J, Ji = cl.jacobian(R), cl.inverse_jacobian(C)
        np.testing.assert_allclose(J, numjac(cl.forward, R, cl.angle_mask), atol=1e-6,
                                   rtol=1e-5)
        np.testing.assert_allclose(Ji, numjac(cl.inverse, C, cl.robot_angle_mask),
                                   atol=1e-6, rtol=1e-5)
        np.testing.assert_allclose(J @ Ji, np.eye(cl.size), atol=1e-8)
        dR, dC = rng.normal(size=cl.size), rng.normal(size=cl.size)
        np.testing.assert_allclose(cl.cluster_velocity(R, dR), J @ dR, atol=1e-9)
        np.testing.assert_allclose(cl.robot_velocity(C, dC), Ji @ dC, atol=1e-9)


@pytest.mark.parametrize("name", sorted(TREES))
def test_turning_the_whole_is_a_rigid_rotation(name):
    cl = make(name)
    rng = np.random.default_rng(4)
    R = random_poses(cl, rng)
    C = cl.forward(R)
    a = 0.7
    # robots rotated about the whole's origin: only the whole's heading changes
    P = R.reshape(-1, 3).copy()
    rel = P[:, :2] - C[:2]
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    P[:, :2] = C[:2] + rel @ rot.T
    P[:, 2] += a
    C_rot = cl.forward(P.ravel())
    expected = C.copy()
    expected[2] += a
    np.testing.assert_allclose(angle_diff(C_rot, expected, cl.angle_mask), 0, atol=1e-9)
    # and from the cluster side: turning thc moves every robot rigidly
    C2 = C.copy()
    C2[2] += a
    np.testing.assert_allclose(angle_diff(cl.inverse(C2), P.ravel(), cl.robot_angle_mask), 0,
                               atol=1e-9)


@pytest.mark.parametrize("name", sorted(TREES))
def test_translating_the_robots_moves_only_the_position(name):
    cl = make(name)
    R = random_poses(cl, np.random.default_rng(5))
    C = cl.forward(R)
    shift = np.zeros(cl.size)
    shift[0::3], shift[1::3] = 3.5, -2.0
    expected = C.copy()
    expected[:2] += (3.5, -2.0)
    np.testing.assert_allclose(angle_diff(cl.forward(R + shift), expected, cl.angle_mask), 0,
                               atol=1e-9)


def test_robots_only_is_planar_of_their_number():
    cl = cs.compose(1, 1, 1, 1, 1)
    ref = PlanarCluster(5, backend="numpy")
    R = random_poses(cl, np.random.default_rng(6))
    np.testing.assert_allclose(cl.forward(R), ref.forward(R), atol=1e-12)
    assert cl.kinds == ref.kinds


def test_line2_leaves_agree_with_planar_of_two():
    line2, planar2 = cs.cluster("line2"), PlanarCluster(2, backend="numpy")
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = rng.normal(0, 5, 6)
        np.testing.assert_allclose(line2.forward(R), planar2.forward(R), atol=1e-12)
        C = line2.forward(R)
        dC = rng.normal(size=6)
        np.testing.assert_allclose(line2.inverse(C), planar2.inverse(C), atol=1e-12)
        np.testing.assert_allclose(line2.robot_velocity(C, dC), planar2.robot_velocity(C, dC),
                                   atol=1e-12)


# ------------------------------------------------------------------ the two paths
@pytest.mark.parametrize("name", sorted(TREES))
def test_compiled_path_matches_the_numpy_reference(name):
    cl = make(name)
    assert cl.backend == "numba"
    rng = np.random.default_rng(8)
    for _ in range(20):
        R = random_poses(cl, rng)
        C = cl._forwardn(R[None])[0]
        dC = rng.normal(size=cl.size)
        np.testing.assert_allclose(angle_diff(cl.forward(R), C, cl.angle_mask), 0, atol=1e-12)
        np.testing.assert_allclose(angle_diff(cl.inverse(C), cl._inversen(C[None])[0],
                                              cl.robot_angle_mask), 0, atol=1e-10)
        np.testing.assert_allclose(cl.robot_velocity(C, dC),
                                   cl._robot_velocityn(C[None], dC[None])[0], atol=1e-10)
        np.testing.assert_allclose(cl.inverse_jacobian(C),
                                   cl._inverse_jacobiann(C[None])[0], atol=1e-10)
        assert cl.condition(C) == pytest.approx(float(cl.condition(C[None])[0]), rel=1e-9)


@pytest.mark.parametrize("name", sorted(TREES))
def test_one_configuration_matches_the_numpy_reference_on_random_batches(name):
    cl = make(name)
    kin = cl.one_configuration()
    assert kin.backend == "numba"
    rng = np.random.default_rng(14)
    Rb = np.stack([random_poses(cl, rng) for _ in range(30)])
    Cb = cl._forwardn(Rb)
    dCb = rng.normal(size=Cb.shape)
    Rref, dRref = cl._inversen(Cb), cl._robot_velocityn(Cb, dCb)
    for R, C, dC, Ri, dRi in zip(Rb, Cb, dCb, Rref, dRref, strict=True):
        got = kin.forward(R)
        assert got is kin.C  # its own buffer, no allocation
        np.testing.assert_allclose(angle_diff(got, C, cl.angle_mask), 0, atol=1e-12)
        np.testing.assert_allclose(angle_diff(kin.inverse(C), Ri, cl.robot_angle_mask), 0,
                                   atol=1e-10)
        np.testing.assert_allclose(kin.robot_velocity(C, dC), dRi, atol=1e-10)
    # out= writes where it is told; two objects do not share their buffers
    out = np.empty(cl.size)
    assert kin.forward(Rb[0], out=out) is out
    other = cl.one_configuration()
    other.forward(Rb[1])
    np.testing.assert_allclose(angle_diff(kin.forward(Rb[0]), Cb[0], cl.angle_mask), 0,
                               atol=1e-12)
    assert not np.allclose(other.C, kin.C)


@pytest.mark.parametrize("n", [2, 3, 4, 7, 12])
def test_planar_one_configuration_matches_its_reference_on_random_batches(n):
    fast, ref = PlanarCluster(n), PlanarCluster(n, backend="numpy")
    kin = fast.one_configuration()
    assert kin.backend == "numba"
    rng = np.random.default_rng(100 + n)
    Rb = rng.normal(0, 5, (30, 3 * n))
    Cb = ref.forward(Rb)
    dCb = rng.normal(size=Cb.shape)
    Rref, dRref = ref.inverse(Cb), ref.robot_velocity(Cb, dCb)
    mask = ref.angle_mask
    for R, C, dC, Ri, dRi in zip(Rb, Cb, dCb, Rref, dRref, strict=True):
        np.testing.assert_allclose(angle_diff(kin.forward(R), C, mask), 0, atol=1e-12)
        np.testing.assert_allclose(angle_diff(kin.inverse(C), Ri, ref.robot_angle_mask), 0,
                                   atol=1e-10)
        np.testing.assert_allclose(kin.robot_velocity(C, dC), dRi, atol=1e-10)


@pytest.mark.parametrize("cl", [PlanarCluster(4), cs.compose(3, 3)], ids=["planar", "composite"])
def test_one_configuration_names_bad_input_and_serves_other_input(cl):
    kin = cl.one_configuration()
    R = random_poses(cl, np.random.default_rng(15)) if isinstance(cl, CompositeCluster) else (
        np.random.default_rng(15).normal(0, 5, cl.size))
    want = cl.forward(R)
    # input the pinned kernels do not take goes the general way, with the same values
    for other in (list(R), R.astype(np.float32).astype(np.float64)[::-1][::-1].copy(),
                  np.repeat(R, 2)[::2]):
        np.testing.assert_allclose(angle_diff(kin.forward(other), want, cl.angle_mask), 0,
                                   atol=1e-6)
    with pytest.raises(ValueError, match="R"):
        kin.forward(np.ones(cl.size - 3))
    with pytest.raises(ValueError, match="R"):
        kin.forward(np.full(cl.size, np.nan))
    with pytest.raises(ValueError, match="out: expected an array of shape"):
        kin.forward(R, out=np.empty(cl.size + 1))
    with pytest.raises(ValueError):
        kin.robot_velocity(np.ones(cl.size), np.ones(cl.size - 1))
    # the compass convention has no pinned kernels: the cluster's own methods serve it
    compass = cl.with_convention("compass").one_configuration()
    assert compass.backend == "numpy"
    np.testing.assert_allclose(compass.forward(R), compass.cluster.forward(R))


@pytest.mark.parametrize("cl", [PlanarCluster(2), PlanarCluster(12), make("pairs-of-pairs"),
                                make("four-triangles"), make("every-leaf")],
                         ids=["planar2", "planar12", "pairs-of-pairs", "four-triangles",
                              "every-leaf"])
def test_forward_robot_velocity_is_the_two_calls_in_one(cl):
    kin = cl.one_configuration()
    rng = np.random.default_rng(16)
    for _ in range(10):
        R = random_poses(cl, rng)
        dC = rng.normal(size=cl.size)
        C_two = kin.forward(R).copy()
        dR_two = kin.robot_velocity(C_two, dC).copy()
        C, dR = kin.forward_robot_velocity(R, dC)
        assert C is kin.C and dR is kin.dR
        # the same kernels: the same values, bit for bit
        np.testing.assert_array_equal(C, C_two)
        np.testing.assert_array_equal(dR, dR_two)
    out = (np.empty(cl.size), np.empty(cl.size))
    got = kin.forward_robot_velocity(R, dC, out=out)
    assert got[0] is out[0] and got[1] is out[1]
    np.testing.assert_array_equal(out[1], dR_two)
    # other input goes the general way with the same values, bad input is named
    C, dR = kin.forward_robot_velocity(list(R), list(dC))
    np.testing.assert_allclose(angle_diff(C, C_two, cl.angle_mask), 0, atol=1e-12)
    np.testing.assert_allclose(dR, dR_two, atol=1e-10)
    with pytest.raises(ValueError, match="R"):
        kin.forward_robot_velocity(np.full(cl.size, np.nan), dC)
    with pytest.raises(ValueError):
        kin.forward_robot_velocity(R, np.ones(cl.size - 1))
    with pytest.raises(ValueError, match="out: expected two arrays of shape"):
        kin.forward_robot_velocity(R, dC, out=(np.empty(cl.size), np.empty(cl.size + 1)))
    with pytest.raises(ValueError, match=r"out: expected two arrays \(C, dR\)"):
        kin.forward_robot_velocity(R, dC, out=np.empty(cl.size))
    compass = cl.with_convention("compass").one_configuration()
    C, dR = compass.forward_robot_velocity(R, dC)
    np.testing.assert_allclose(C, compass.cluster.forward(R))
    np.testing.assert_allclose(dR, compass.cluster.robot_velocity(C, dC), atol=1e-10)


def test_the_reference_is_the_chain_rule_written_out():
    # a plain composition, by hand, of two triangles through planar(2)
    cl = cs.compose(3, 3)
    tri, top = cs.cluster("triangle3"), PlanarCluster(2, backend="numpy")
    R = random_poses(cl, np.random.default_rng(9))
    C1, C2 = tri.forward(R[:9]), tri.forward(R[9:])
    whole = top.forward(np.concatenate([C1[:3], C2[:3]]))
    np.testing.assert_allclose(cl.forward(R), np.concatenate([whole, C1[3:], C2[3:]]),
                               atol=1e-12)


def test_batches_give_each_configuration_its_own_values():
    cl = make("pairs-of-pairs")
    rng = np.random.default_rng(10)
    Rb = np.stack([random_poses(cl, rng) for _ in range(5)]).reshape(5, cl.size)
    Cb = cl.forward(Rb)
    assert Cb.shape == (5, cl.size)
    for i in range(5):
        np.testing.assert_allclose(angle_diff(Cb[i], cl.forward(Rb[i]), cl.angle_mask), 0,
                                   atol=1e-12)
    np.testing.assert_allclose(cl.inverse_jacobian(Cb)[2], cl.inverse_jacobian(Cb[2]),
                               atol=1e-10)


def test_leaves_without_a_compiled_kernel_take_the_numpy_path():
    cl = cs.compose(cs.cluster("triangle3[213]"), 3, ROBOT)
    assert cl.backend == "numpy"
    R = well_conditioned(cl, np.random.default_rng(11))
    C = cl.forward(R)
    np.testing.assert_allclose(angle_diff(cl.inverse(C), R, cl.robot_angle_mask), 0,
                               atol=1e-9)
    np.testing.assert_allclose(cl.inverse_jacobian(C),
                               numjac(cl.inverse, C, cl.robot_angle_mask), atol=1e-6,
                               rtol=1e-5)


# ------------------------------------------------------------------ robots leaving a composite
def test_subcluster_shrinks_or_removes_the_leaves_that_lose_robots():
    body = make("four-triangles")
    every = list(range(12))
    assert body.subcluster(every) is body
    # a triangle that loses a robot becomes line2; its siblings keep their variables' names
    eleven = body.without(4)
    assert eleven.tree == "(triangle3, line2, triangle3, triangle3)" and eleven.n == 11
    assert "s2_d" in eleven.cluster_vars and "s2_beta" not in eleven.cluster_vars
    # one robot left: a single-robot part, its psi its heading relative to the whole
    ten = eleven.without(3)
    assert ten.tree == "(triangle3, robot, triangle3, triangle3)"
    assert ten.cluster_variables[ten.index("psi2")].kind == "relative"
    assert not any(v.startswith("s2_") for v in ten.cluster_vars)
    # none left: the part is removed and the later parts are numbered anew
    nine = ten.without(3)
    assert nine.tree == "(triangle3, triangle3, triangle3)"
    assert nine.part_names == ("s1", "s3", "s4") and "s3_beta" in nine.cluster_vars
    # an inner node left with one part is that part; the root left with one is that part
    pairs = make("pairs-of-pairs")
    assert pairs.subcluster([0, 1, 4, 5, 6, 7, 8, 9, 10, 11]).tree == (
        "(line2, (line2, line2), (line2, line2))")
    assert pairs.subcluster([0, 1]).name == "line2"
    mixed = make("mixed-depth")
    assert mixed.subcluster([0, 2, 3, 4, 5]).tree == "(robot, (line2, (robot, robot)))"
    assert mixed.subcluster([4, 5, 6]).tree == "(robot, line2)"
    assert make("every-leaf").subcluster(range(1, 14)).tree == (
        "(line2, triangle3_skew, cross4, robot, planar(3))")  # planar(4) keeps planar
    # the convention is kept; bad indices are named
    assert body.with_convention("compass").without(0).convention == "compass"
    for keep, message in (([0], "at least 2 robots"), ([0, 12], "out of range"),
                          ([1, 1, 2], "appears twice")):
        with pytest.raises(ValueError, match=message):
            body.subcluster(keep)
    with pytest.raises(ValueError, match=r"robot: expected a robot index in 0\.\.11"):
        body.without(12)


@pytest.mark.parametrize("keep", [[0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11], [0, 1, 2, 3, 6, 7, 8],
                                  [1, 2, 4, 8, 9, 10, 11]])
def test_a_composite_subcluster_keeps_the_kept_robots_desired_motion(keep):
    from clusterspace.control.membership import ReexpressedMotion, robot_rows

    body = make("four-triangles")
    sub = body.subcluster(keep)
    assert sub.n == len(keep) and sub.backend == "numba"
    rng = np.random.default_rng(16)
    R = well_conditioned(body, rng)
    C, dC = body.forward(R), rng.normal(size=body.size)
    motion = ReexpressedMotion(lambda t: (C, dC), body, sub, keep)
    Ck, dCk = motion(0.0)
    rows = robot_rows(body, keep)
    # exactly the kept robots' poses and velocities, in the smaller tree's variables
    np.testing.assert_allclose(angle_diff(sub.inverse(Ck), R[rows], sub.robot_angle_mask), 0,
                               atol=1e-9)
    np.testing.assert_allclose(sub.robot_velocity(Ck, dCk), body.robot_velocity(C, dC)[rows],
                               atol=1e-9)
    # a leaf untouched by the change keeps its own variables' values
    for name in ("s1_p", "s1_q", "s1_beta", "s4_beta"):
        if name in sub.cluster_vars:
            assert Ck[sub.index(name)] == pytest.approx(C[body.index(name)], abs=1e-9)


def test_compass_convention_flips_the_angles():
    enu = cs.compose(3, 3)
    compass = cs.compose(3, 3, convention="compass")
    R = random_poses(enu, np.random.default_rng(12))
    Rc = R.copy()
    Rc[2::3] = np.pi / 2 - R[2::3]
    C, Cc = enu.forward(R), compass.forward(Rc)
    assert Cc[2] == pytest.approx(cs.wrap_angle(np.pi / 2 - C[2]))
    np.testing.assert_allclose(angle_diff(Cc[3:], -C[3:] * np.where(enu.angle_mask[3:], 1, -1),
                                          compass.angle_mask[3:]), 0, atol=1e-9)


# ------------------------------------------------------------------ singular, errors
def test_part_one_at_the_centroid_is_singular():
    cl = cs.compose(1, 1, 3)
    C = cl.vector({"d": 0.0, "u2": 4.0, "v2": 1.0, "s3_p": 3.0, "s3_q": 3.0, "s3_beta": 1.0})
    assert cl.condition(C) == math.inf
    with pytest.raises(SingularConfigurationError):
        cl.robot_velocity(C, np.ones(cl.size))
    C[cl.index("d")] = 1e-3
    assert 1e3 < cl.condition(C) < math.inf


@pytest.mark.parametrize(("parts", "message"), [
    ((3,), "at least 2 parts"),
    (("hexagon", 3), "parts[0]: unknown cluster 'hexagon'"),
    ((3, (2, "triangle3_4dof")), "parts[1][1]: 'triangle3_4dof' is not a planar cluster"),
    ((3, 0), "parts[1]: expected a number of robots >= 1"),
    ((3, 2.5), "parts[1]: expected a part"),
])
def test_bad_trees_are_named(parts, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        cs.compose(*parts)


def test_bad_names_are_rejected():
    with pytest.raises(ValueError, match="distinct"):
        cs.compose(3, 3, names=("a", "a"))
    with pytest.raises(ValueError, match="expected 2 names"):
        cs.compose(3, 3, names=("a",))


def test_the_registry_builds_composites():
    cl = cs.cluster("composite", parts=[[2, 2], [2, 2], [2, 2]])
    assert isinstance(cl, CompositeCluster) and cl.n == 12
    assert "composite" in cs.cluster_names()
    with pytest.raises(ValueError, match="expected the parameter parts"):
        cs.cluster("composite")


def test_a_scenario_names_a_bad_tree():
    from clusterspace.scenario import ScenarioError, load_scenario
    from clusterspace.scenario.schema import parse_scenario

    sc = load_scenario("triangles-12")
    data = json.loads(sc.model_dump_json(exclude={"source"}))
    data["cluster_params"] = {"parts": ["triangle3", "hexagon"]}
    with pytest.raises(ScenarioError, match=r"cluster_params: parts\[1\]: unknown cluster"):
        parse_scenario(data)


# ------------------------------------------------------------------ planar, one configuration
@pytest.mark.parametrize("n", [2, 3, 5, 12])
def test_planar_one_configuration_inverse_matches_its_reference(n):
    fast, ref = PlanarCluster(n), PlanarCluster(n, backend="numpy")
    assert fast.backend == "numba"
    rng = np.random.default_rng(n)
    for _ in range(20):
        C = ref.forward(rng.normal(0, 5, 3 * n))
        C[3:3 + n] += rng.uniform(-3, 3, n)  # headings that need wrapping
        np.testing.assert_array_equal(fast.inverse(C), ref.inverse(C))
    with pytest.raises(ValueError, match="C"):
        fast.inverse(np.full(3 * n, np.nan))


# ------------------------------------------------------------------ the bundled scenario
def test_triangles_12_moves_as_one_body_regroups_and_converges(tmp_path):
    out = subprocess.run([sys.executable, "-m", "clusterspace", "run", "triangles-12",
                          "--out", str(tmp_path / "run")], capture_output=True, text=True,
                         env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"}, timeout=900)
    assert out.returncode == 0, out.stderr
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    sc = cs.scenario.load_scenario("triangles-12")
    assert len(sc.controlled) == 24
    for name in sc.controlled:
        v = metrics["variables"][name]
        rms = math.sqrt(v["mse_true"])
        # the README's tolerance: within 0.1 m or 1 deg (RMS of the true state over the
        # scoring window, the last 10 s)
        assert rms < (0.1 if v["unit"] == "m" else math.radians(1.0)), (name, rms)
    assert (tmp_path / "run" / "overhead.png").stat().st_size > 0
    # the regrouping happened: the true parts' layout at the end is the line of triangles
    import csv

    with open(tmp_path / "run" / "timeseries.csv") as f:
        last = list(csv.DictReader(f))[-1]
    assert float(last["true_d"]) == pytest.approx(15.0, abs=0.1)
    assert float(last["true_u2"]) == pytest.approx(5.0, abs=0.1)
    assert float(last["true_thc"]) == pytest.approx(math.radians(45.0), abs=0.02)


def test_without_numba_the_numpy_reference_serves_the_same_values():
    cl = make("four-triangles")
    R = random_poses(cl, np.random.default_rng(13))
    C = cl.forward(R)
    code = ("import json, sys, numpy as np, clusterspace as cs\n"
            "cl = cs.compose(3, 3, 3, 3)\n"
            "R = np.array(json.loads(sys.argv[1]))\n"
            "C = cl.forward(R)\n"
            "dR = cl.robot_velocity(C, np.ones(36))\n"
            "print(json.dumps([cl.backend, C.tolist(), dR.tolist()]))")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(R.tolist())],
                         capture_output=True, text=True, timeout=300,
                         env={"PYTHONPATH": str(SRC), "CLUSTERSPACE_JIT": "0"})
    assert out.returncode == 0, out.stderr
    backend, C0, dR0 = json.loads(out.stdout)
    assert backend == "numpy"
    np.testing.assert_allclose(angle_diff(C0, C, cl.angle_mask), 0, atol=1e-12)
    np.testing.assert_allclose(dR0, cl.robot_velocity(C, np.ones(36)), atol=1e-10)
