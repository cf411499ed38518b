"""The built-in clusters, defined in sympy exactly as a user would define one.

Each fixed-size built-in is a sympy definition passed through
:func:`~clusterspace.kinematics.symbolic.define_cluster`'s machinery. The generated numeric
source is stored in ``_generated/<name>.py`` so that loading a built-in needs numpy only;
``python -m clusterspace.kinematics.builtins --write`` regenerates it, and the test suite checks
the stored files against a fresh generation.

All definitions use the project's ENU convention (docs/design.md §2): x east, y north, angles
counter-clockwise from +x. Robot vectors are per-robot blocks ``(x1, y1, th1, x2, ...)``;
the 3-D clusters (``*_4dof``, ``*_6dof``, docs/kinematics-3d.md) take ``(x1, y1, z1, yaw1,
...)`` or ``(x1, y1, z1, roll1, pitch1, yaw1, ...)``.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clusterspace.kinematics.cluster import (
    Cluster,
    RelabelledCluster,
    Variable,
    default_compass_rule,
)
from clusterspace.kinematics.planar import PlanarCluster
from clusterspace.kinematics.spatial import SpatialCluster

__all__ = ["BUILTINS", "cluster", "cluster_names"]

_GENERATED = Path(__file__).with_name("_generated")


@dataclass(frozen=True)
class Builtin:
    """A fixed-size built-in cluster: metadata plus its sympy definition."""

    name: str
    n: int
    summary: str
    doc: str
    singularities: tuple[str, ...]
    # (name, kind, unit, doc) per cluster variable
    variables: tuple[tuple[str, str, str, str], ...]
    sympy_definition: Callable[[], tuple[list[Any], list[Any], list[Any]]]
    # DOFs per robot (m = p + r) and the names of one robot's variables, suffixed 1 .. n
    m: int = 3
    p: int = 2
    r: int = 1
    robot_names: tuple[str, ...] = ("x", "y", "th")
    # sympy's common-subexpression optimisations (None: fast for the large 6-DOF definitions)
    cse: str | None = "basic"

    def robot_var_names(self) -> list[str]:
        """Robot variable names in robot-vector order, for example ``x1, y1, th1, x2, ...``."""
        return [f"{a}{i}" for i in range(1, self.n + 1) for a in self.robot_names]

    def cluster_variables(self) -> tuple[Variable, ...]:
        return tuple(
            Variable(nm, kind, unit, default_compass_rule(kind, unit), doc)
            for nm, kind, unit, doc in self.variables
        )

    def define_args(self) -> dict[str, Any]:
        """Arguments of ``define_cluster`` for this built-in (imports sympy)."""
        robot, fwd, inv = self.sympy_definition()
        return dict(
            name=self.name,
            robot_vars=robot,
            cluster_vars=[
                (nm, kind, e, unit, None, doc)
                for (nm, kind, unit, doc), e in zip(self.variables, fwd, strict=True)
            ],
            inverse=inv,
            m=self.m,
            p=self.p,
            r=self.r,
            doc=self.doc,
            singularities=self.singularities,
            cse_optimizations=self.cse,
        )


def _robot_symbols(n: int):
    import sympy as sp

    syms = []
    for i in range(1, n + 1):
        syms += list(sp.symbols(f"x{i} y{i} th{i}", real=True))
    return syms


def _cluster_symbols(b: str):
    import sympy as sp

    return sp.symbols(b, real=True)


# ---------------------------------------------------------------------------- line2
def _line2():
    import sympy as sp

    x1, y1, t1, x2, y2, t2 = R = _robot_symbols(2)
    thc_f = sp.atan2(y1 - y2, x1 - x2)
    fwd = [
        (x1 + x2) / 2,
        (y1 + y2) / 2,
        thc_f,
        t1 - thc_f,
        t2 - thc_f,
        sp.sqrt((x1 - x2) ** 2 + (y1 - y2) ** 2) / 2,
    ]
    xc, yc, thc, phi1, phi2, d = _cluster_symbols("xc yc thc phi1 phi2 d")
    inv = [
        xc + d * sp.cos(thc), yc + d * sp.sin(thc), thc + phi1,
        xc - d * sp.cos(thc), yc - d * sp.sin(thc), thc + phi2,
    ]
    return R, fwd, inv


LINE2 = Builtin(
    name="line2",
    n=2,
    summary="2 planar robots as a line segment (paper appendix)",
    doc=(
        "Two planar robots as a line segment (paper Sec. V-A and appendix, in ENU).\n"
        "Frame {C} at the midpoint, x axis pointing at robot 1."
    ),
    singularities=("d = 0: the robots coincide (thc undefined, J^-1 loses rank)",),
    variables=(
        ("xc", "position", "m", "midpoint, east"),
        ("yc", "position", "m", "midpoint, north"),
        ("thc", "orientation", "rad", "direction from robot 2 to robot 1"),
        ("phi1", "relative", "rad", "heading of robot 1 minus thc"),
        ("phi2", "relative", "rad", "heading of robot 2 minus thc"),
        ("d", "shape", "m", "half the distance between the robots"),
    ),
    sympy_definition=_line2,
)


# ---------------------------------------------------------------------------- line3
def _line3():
    import sympy as sp

    x1, y1, t1, x2, y2, t2, x3, y3, t3 = R = _robot_symbols(3)
    ex, ey = x1 - x3, y1 - y3
    L_f = sp.sqrt(ex**2 + ey**2)
    thc_f = sp.atan2(ey, ex)
    mx, my = (x1 + x3) / 2, (y1 + y3) / 2
    fwd = [
        (x1 + x2 + x3) / 3,
        (y1 + y2 + y3) / 3,
        thc_f,
        t1 - thc_f,
        t2 - thc_f,
        t3 - thc_f,
        L_f,
        ((x2 - mx) * ex + (y2 - my) * ey) / L_f,
        (ex * (y2 - my) - ey * (x2 - mx)) / L_f,
    ]
    xc, yc, thc, phi1, phi2, phi3, L, a, b = _cluster_symbols("xc yc thc phi1 phi2 phi3 L a b")
    c, s = sp.cos(thc), sp.sin(thc)
    # the bar's midpoint: the centroid is the midpoint + (a e + b n) / 3
    Mx = xc - (a * c - b * s) / 3
    My = yc - (a * s + b * c) / 3
    inv = [
        Mx + L / 2 * c, My + L / 2 * s, thc + phi1,
        Mx + a * c - b * s, My + a * s + b * c, thc + phi2,
        Mx - L / 2 * c, My - L / 2 * s, thc + phi3,
    ]
    return R, fwd, inv


LINE3 = Builtin(
    name="line3",
    n=3,
    summary="3 planar robots as a line or bar (L, a, b): regular where triangle3 is not",
    doc=(
        "Three planar robots as a line (bar from robot 3 to robot 1, robot 2 placed by\n"
        "(a, b) from the bar's midpoint). Frame {C} at the centroid, x axis along the bar.\n"
        "b = 0 is a straight line, a = 0 evenly spaced: a straight line with robot 1 in the\n"
        "middle, singular in triangle3, is an ordinary shape here (paper Sec. VIII-A)."
    ),
    singularities=("L = 0: robots 1 and 3 coincide (thc undefined)",),
    variables=(
        ("xc", "position", "m", "centroid, east"),
        ("yc", "position", "m", "centroid, north"),
        ("thc", "orientation", "rad", "direction from robot 3 to robot 1"),
        ("phi1", "relative", "rad", "heading of robot 1 minus thc"),
        ("phi2", "relative", "rad", "heading of robot 2 minus thc"),
        ("phi3", "relative", "rad", "heading of robot 3 minus thc"),
        ("L", "shape", "m", "length: distance from robot 3 to robot 1"),
        ("a", "shape", "m", "robot 2 along the bar from its midpoint"),
        ("b", "shape", "m", "robot 2 to the left of the bar (0: a line)"),
    ),
    sympy_definition=_line3,
)


# ---------------------------------------------------------------------------- triangle3
def _triangle_centroid(R):
    x1, y1, _, x2, y2, _, x3, y3, _ = R
    return (x1 + x2 + x3) / 3, (y1 + y2 + y3) / 3


def _triangle3():
    import sympy as sp

    R = _robot_symbols(3)
    x1, y1, t1, x2, y2, t2, x3, y3, t3 = R
    xc_f, yc_f = _triangle_centroid(R)
    thc_f = sp.atan2(y1 - yc_f, x1 - xc_f)
    u2x, u2y, u3x, u3y = x2 - x1, y2 - y1, x3 - x1, y3 - y1
    fwd = [
        xc_f, yc_f, thc_f, t1 - thc_f, t2 - thc_f, t3 - thc_f,
        sp.sqrt(u2x**2 + u2y**2),
        sp.sqrt(u3x**2 + u3y**2),
        # signed: positive when robot 3 is counter-clockwise of robot 2 seen from robot 1
        sp.atan2(u2x * u3y - u2y * u3x, u2x * u3x + u2y * u3y),
    ]
    xc, yc, thc, phi1, phi2, phi3, p, q, beta = _cluster_symbols(
        "xc yc thc phi1 phi2 phi3 p q beta"
    )
    rr = sp.sqrt(p**2 + q**2 + 2 * p * q * sp.cos(beta))  # |u2 + u3| = 3 |r1 - c|
    a2 = sp.atan2(q * sp.sin(beta), p + q * sp.cos(beta))
    X1 = xc + rr / 3 * sp.cos(thc)
    Y1 = yc + rr / 3 * sp.sin(thc)
    inv = [
        X1, Y1, thc + phi1,
        X1 - p * sp.cos(thc - a2), Y1 - p * sp.sin(thc - a2), thc + phi2,
        X1 - q * sp.cos(thc - a2 + beta), Y1 - q * sp.sin(thc - a2 + beta), thc + phi3,
    ]
    return R, fwd, inv


TRIANGLE3 = Builtin(
    name="triangle3",
    n=3,
    summary="3 planar robots as a triangle (p, q, beta), exact",
    doc=(
        "Three planar robots as a triangle (paper Sec. V-B), exact for any side lengths.\n"
        "Frame {C} at the centroid, x axis pointing at robot 1. p = |r2 - r1|, q = |r3 - r1|;\n"
        "beta is the signed angle at robot 1 from side 1-2 to side 1-3, positive when robot 3\n"
        "is counter-clockwise of robot 2 seen from robot 1 (so a triangle and its mirror image\n"
        "differ in the sign of beta). The paper's printed inverse is exact only for p = q."
    ),
    singularities=(
        "p = 0 or q = 0: two robots coincide",
        "p = q and beta = +-pi: robots in a line with robot 1 in the middle, at the centroid "
        "(thc undefined); use beta near 0 (robot 1 at an end) for a line instead",
        "condition(C) of J^-1 at p = q = 10 m: about 17 at beta = 90 deg, 2.5e3 at 179 deg",
    ),
    variables=(
        ("xc", "position", "m", "centroid, east"),
        ("yc", "position", "m", "centroid, north"),
        ("thc", "orientation", "rad", "direction from centroid to robot 1"),
        ("phi1", "relative", "rad", "heading of robot 1 minus thc"),
        ("phi2", "relative", "rad", "heading of robot 2 minus thc"),
        ("phi3", "relative", "rad", "heading of robot 3 minus thc"),
        ("p", "shape", "m", "side length robot 1 to robot 2"),
        ("q", "shape", "m", "side length robot 1 to robot 3"),
        ("beta", "shape", "rad", "signed angle at robot 1 from side 1-2 to side 1-3"),
    ),
    sympy_definition=_triangle3,
)


# ---------------------------------------------------------------------------- triangle3_skew
def _triangle3_skew():
    import sympy as sp

    R = _robot_symbols(3)
    x1, y1, t1, x2, y2, t2, x3, y3, t3 = R
    xc_f, yc_f = _triangle_centroid(R)
    mx, my = xc_f - x1, yc_f - y1  # the median from robot 1, toward the centroid
    u2x, u2y, u3x, u3y = x2 - x1, y2 - y1, x3 - x1, y3 - y1
    a2 = sp.atan2(mx * u2y - my * u2x, mx * u2x + my * u2y)
    a3 = sp.atan2(mx * u3y - my * u3x, mx * u3x + my * u3y)
    thc_f = sp.atan2(-my, -mx)
    fwd = [
        xc_f, yc_f, thc_f, t1 - thc_f, t2 - thc_f, t3 - thc_f,
        sp.sqrt(mx**2 + my**2),
        a3 - a2,
        (a2 + a3) / 2,
    ]
    xc, yc, thc, phi1, phi2, phi3, d, beta, xi = _cluster_symbols(
        "xc yc thc phi1 phi2 phi3 d beta xi"
    )
    # Side lengths from the centroid condition (r2 - r1) + (r3 - r1) = 3 (c - r1).
    p = 3 * d * sp.sin(xi + beta / 2) / sp.sin(beta)
    q = 3 * d * sp.sin(beta / 2 - xi) / sp.sin(beta)
    X1 = xc + d * sp.cos(thc)
    Y1 = yc + d * sp.sin(thc)
    inv = [
        X1, Y1, thc + phi1,
        X1 - p * sp.cos(thc + xi - beta / 2), Y1 - p * sp.sin(thc + xi - beta / 2), thc + phi2,
        X1 - q * sp.cos(thc + xi + beta / 2), Y1 - q * sp.sin(thc + xi + beta / 2), thc + phi3,
    ]
    return R, fwd, inv


TRIANGLE3_SKEW = Builtin(
    name="triangle3_skew",
    n=3,
    summary="3 planar robots as a triangle with Table I's (d, beta, xi): size, lead angle, skew",
    doc=(
        "Three planar robots as a triangle with the paper's Table I shape variables.\n"
        "Frame {C} at the centroid, x axis pointing at robot 1 (the lead robot).\n"
        "d (size): distance from the centroid to robot 1.\n"
        "beta (lead angle): signed interior angle at robot 1 from side 1-2 to side 1-3, the same\n"
        "  angle as triangle3's beta.\n"
        "xi (skew): angle from the median through robot 1 to the bisector of the lead angle,\n"
        "  i.e. the mean of the angles that sides 1-2 and 1-3 make with the median; 0 for an\n"
        "  isosceles triangle (p = q), in (-|beta|/2, |beta|/2) for any proper triangle.\n"
        "Side lengths: p = 3 d sin(xi + beta/2) / sin(beta), q = 3 d sin(beta/2 - xi) / sin(beta)."
    ),
    singularities=(
        "beta = 0 or +-pi: robots in a line (the triangle is flat; sin(beta) = 0)",
        "d = 0: robot 1 at the centroid (thc undefined)",
        "xi = +-beta/2: robot 2 or robot 3 on top of robot 1",
    ),
    variables=(
        ("xc", "position", "m", "centroid, east"),
        ("yc", "position", "m", "centroid, north"),
        ("thc", "orientation", "rad", "direction from centroid to robot 1"),
        ("phi1", "relative", "rad", "heading of robot 1 minus thc"),
        ("phi2", "relative", "rad", "heading of robot 2 minus thc"),
        ("phi3", "relative", "rad", "heading of robot 3 minus thc"),
        ("d", "shape", "m", "size: distance from centroid to robot 1"),
        ("beta", "shape", "rad", "lead angle: signed interior angle at robot 1"),
        ("xi", "shape", "rad", "skew: bisector of the lead angle relative to the median"),
    ),
    sympy_definition=_triangle3_skew,
)


# ---------------------------------------------------------------------------- cross4
def _cross4():
    import sympy as sp

    R = _robot_symbols(4)
    x1, y1, t1, x2, y2, t2, x3, y3, t3, x4, y4, t4 = R
    xc_f, yc_f = (x1 + x2 + x3 + x4) / 4, (y1 + y2 + y3 + y4) / 4
    hx, hy = x1 - x3, y1 - y3  # height bar, robot 3 to robot 1
    wx, wy = x2 - x4, y2 - y4  # width bar, robot 4 to robot 2
    o_f = sp.sqrt(hx**2 + hy**2)
    p_f = sp.sqrt(wx**2 + wy**2)
    thc_f = sp.atan2(hy, hx)
    cross_hw = hx * wy - hy * wx
    beta_f = sp.atan2(cross_hw, hx * wx + hy * wy)
    # w = mid24 - mid13 = q e_h - r e_w; solve with cross products (e_h x e_w = sin beta).
    gx = (x2 + x4 - x1 - x3) / 2
    gy = (y2 + y4 - y1 - y3) / 2
    q_f = (gx * wy - gy * wx) * o_f / cross_hw
    r_f = (gx * hy - gy * hx) * p_f / cross_hw
    fwd = [xc_f, yc_f, thc_f, t1 - thc_f, t2 - thc_f, t3 - thc_f, t4 - thc_f,
           o_f, p_f, q_f, r_f, beta_f]
    xc, yc, thc, phi1, phi2, phi3, phi4, o, p, q, r, beta = _cluster_symbols(
        "xc yc thc phi1 phi2 phi3 phi4 o p q r beta"
    )
    ehx, ehy = sp.cos(thc), sp.sin(thc)
    ewx, ewy = sp.cos(thc + beta), sp.sin(thc + beta)
    Xx = xc + (q * ehx + r * ewx) / 2  # the crossing point of the two bars
    Xy = yc + (q * ehy + r * ewy) / 2
    inv = [
        Xx + (o / 2 - q) * ehx, Xy + (o / 2 - q) * ehy, thc + phi1,
        Xx + (p / 2 - r) * ewx, Xy + (p / 2 - r) * ewy, thc + phi2,
        Xx - (o / 2 + q) * ehx, Xy - (o / 2 + q) * ehy, thc + phi3,
        Xx - (p / 2 + r) * ewx, Xy - (p / 2 + r) * ewy, thc + phi4,
    ]
    return R, fwd, inv


CROSS4 = Builtin(
    name="cross4",
    n=4,
    summary="4 planar robots as a cross (o, p, q, r, beta), Table I",
    doc=(
        "Four planar robots as a cross of two bars (paper Table I): the height bar joins robot 3\n"
        "to robot 1, the width bar robot 4 to robot 2. Frame {C} at the centroid of the four\n"
        "robots, x axis along the height bar, pointing toward robot 1.\n"
        "o (height) = |r1 - r3|; p (width) = |r2 - r4|;\n"
        "beta (skew): signed angle from the height bar (3->1) to the width bar (4->2); pi/2 for\n"
        "  a right-angled cross;\n"
        "q (height offset): where the bars' lines cross, measured from the height bar's\n"
        "  midpoint toward robot 1; r (width offset): the same along the width bar, toward\n"
        "  robot 2. q = r = 0 and beta = pi/2 is a symmetric plus sign."
    ),
    singularities=(
        "beta = 0 or +-pi: the bars are parallel and never cross (q, r undefined)",
        "o = 0 or p = 0: the two robots of a bar coincide",
    ),
    variables=(
        ("xc", "position", "m", "centroid, east"),
        ("yc", "position", "m", "centroid, north"),
        ("thc", "orientation", "rad", "direction of the height bar, robot 3 to robot 1"),
        ("phi1", "relative", "rad", "heading of robot 1 minus thc"),
        ("phi2", "relative", "rad", "heading of robot 2 minus thc"),
        ("phi3", "relative", "rad", "heading of robot 3 minus thc"),
        ("phi4", "relative", "rad", "heading of robot 4 minus thc"),
        ("o", "shape", "m", "height: length of the bar 3-1"),
        ("p", "shape", "m", "width: length of the bar 4-2"),
        ("q", "shape", "m", "height offset: crossing point from the middle of bar 3-1"),
        ("r", "shape", "m", "width offset: crossing point from the middle of bar 4-2"),
        ("beta", "shape", "rad", "skew: signed angle from bar 3-1 to bar 4-2"),
    ),
    sympy_definition=_cross4,
)

# ---------------------------------------------------------------------------- 3-D clusters
# World ENU, body frames REP-103, R = Rz(yaw) Ry(pitch) Rx(roll) (docs/kinematics-3d.md).
# 4-DOF robots (blimps, AUVs, multirotors): (x, y, z, yaw) each; 6-DOF robots (aircraft,
# spacecraft): (x, y, z, roll, pitch, yaw) each. Relative orientations: 4-DOF
# phi_i = yaw_i - yawc; 6-DOF the roll, pitch and yaw of R_c^T R_i, named rel_roll_i,
# rel_pitch_i, rel_yaw_i.
ROBOT_4DOF = ("x", "y", "z", "yaw")
ROBOT_6DOF = ("x", "y", "z", "roll", "pitch", "yaw")


def _robot_symbols_3d(n: int, names: tuple[str, ...]):
    import sympy as sp

    return [sp.Symbol(f"{a}{i}", real=True) for i in range(1, n + 1) for a in names]


def _blocks(R, m: int):
    return [R[k : k + m] for k in range(0, len(R), m)]


def _relative_6dof(X, Y, Z, sx, sy, sz, robot):
    """Forward: (rel_roll, rel_pitch, rel_yaw) of robot (x, y, z, roll, pitch, yaw), the Euler
    angles of ``M = R_c^T R_i``, for a cluster frame with axes ``X / sx``, ``Y / sy``,
    ``Z / sz`` (sympy 3-vectors and their positive lengths).

    Written on the unnormalised axes, each angle an ``atan2`` of dot products with the
    normalisations that cancel left out: the generated derivatives are many times shorter
    (and sympy's common-subexpression pass minutes faster) than with ``euler_zyx(R_c^T R_i)``.
    """
    import sympy as sp

    from clusterspace.kinematics.symbolic import rotation_zyx

    _, _, _, roll, pitch, yaw = robot
    Ri = rotation_zyx(yaw, pitch, roll)
    col0, col1, col2 = Ri[:, 0], Ri[:, 1], Ri[:, 2]
    yaw_r = sp.atan2(Y.dot(col0) * sx, X.dot(col0) * sy)  # atan2(M10, M00)
    pitch_r = sp.asin(-Z.dot(col0) / sz)  # asin(-M20)
    roll_r = sp.atan2(Z.dot(col1), Z.dot(col2))  # atan2(M21, M22)
    return [roll_r, pitch_r, yaw_r]


def _robot_6dof(Rc, rel):
    """Inverse: a robot's (roll, pitch, yaw) from the cluster rotation ``Rc`` and its
    relative (rel_roll, rel_pitch, rel_yaw)."""
    from clusterspace.kinematics.symbolic import euler_zyx, rotation_zyx

    roll_r, pitch_r, yaw_r = rel
    yaw, pitch, roll = euler_zyx(Rc * rotation_zyx(yaw_r, pitch_r, roll_r))
    return [roll, pitch, yaw]


def _rel_names(n: int) -> list[str]:
    return [f"rel_{a}{i}" for i in range(1, n + 1) for a in ("roll", "pitch", "yaw")]


def _rel_variables(n: int, six: bool) -> tuple[tuple[str, str, str, str], ...]:
    if not six:
        return tuple((f"phi{i}", "relative", "rad", f"yaw of robot {i} minus yawc")
                     for i in range(1, n + 1))
    out = []
    for i in range(1, n + 1):
        out += [
            (f"rel_roll{i}", "relative", "rad", f"roll of robot {i} in the cluster frame"),
            (f"rel_pitch{i}", "relative", "rad", f"pitch of robot {i} in the cluster frame"),
            (f"rel_yaw{i}", "relative", "rad", f"yaw of robot {i} in the cluster frame"),
        ]
    return tuple(out)


def _line2_3d(six: bool):
    import sympy as sp

    from clusterspace.kinematics.symbolic import rotation_zyx

    m = 6 if six else 4
    R = _robot_symbols_3d(2, ROBOT_6DOF if six else ROBOT_4DOF)
    r1, r2 = _blocks(R, m)
    Dx, Dy, Dz = r1[0] - r2[0], r1[1] - r2[1], r1[2] - r2[2]
    h = sp.sqrt(Dx**2 + Dy**2)
    L = sp.sqrt(Dx**2 + Dy**2 + Dz**2)
    yawc_f = sp.atan2(Dy, Dx)
    fwd = [(r1[0] + r2[0]) / 2, (r1[1] + r2[1]) / 2, (r1[2] + r2[2]) / 2,
           yawc_f, sp.atan2(-Dz, h)]
    if six:
        # R_c = Rz(yawc) Ry(pitchc) from D directly (no trigonometry of atan2): columns
        # x = D / |D|, y = (-Dy, Dx, 0) / h, z = x cross y = (-Dx Dz, -Dy Dz, h^2) / (h |D|)
        X = sp.Matrix([Dx, Dy, Dz])
        Y = sp.Matrix([-Dy, Dx, 0])
        Z = sp.Matrix([-Dx * Dz, -Dy * Dz, Dx**2 + Dy**2])
        for rb in (r1, r2):
            fwd += _relative_6dof(X, Y, Z, L, h, h * L, rb)
    else:
        fwd += [r1[3] - yawc_f, r2[3] - yawc_f]
    fwd.append(L / 2)
    names = "xc yc zc yawc pitchc " + (" ".join(_rel_names(2)) if six else "phi1 phi2") + " d"
    C = _cluster_symbols(names)
    xc, yc, zc, yawc, pitchc = C[:5]
    d = C[-1]
    e = [sp.cos(yawc) * sp.cos(pitchc), sp.sin(yawc) * sp.cos(pitchc), -sp.sin(pitchc)]
    p1 = [xc + d * e[0], yc + d * e[1], zc + d * e[2]]
    p2 = [xc - d * e[0], yc - d * e[1], zc - d * e[2]]
    if six:
        Rc = rotation_zyx(yawc, pitchc, 0)
        inv = p1 + _robot_6dof(Rc, C[5:8]) + p2 + _robot_6dof(Rc, C[8:11])
    else:
        inv = p1 + [yawc + C[5]] + p2 + [yawc + C[6]]
    return R, fwd, inv


_LINE2_3D_DOC = (
    "Two {kind} robots as a line segment in 3-D (world ENU, body REP-103).\n"
    "Frame {{C}} at the midpoint, x axis along D = r1 - r2 (pointing at robot 1):\n"
    "yawc = atan2(Dy, Dx), pitchc = atan2(-Dz, hypot(Dx, Dy)) (positive: robot 1 below\n"
    "robot 2), R_c = Rz(yawc) Ry(pitchc); a line has no roll. d = |D| / 2.\n"
    "{rel}"
)
_LINE2_3D_SINGULAR = (
    "d = 0: the robots coincide (yawc, pitchc undefined)",
    "pitchc = +-90 deg: the line is vertical (yawc undefined; J^-1 loses rank)",
)
_POS3 = (
    ("xc", "position", "m", "cluster origin, east"),
    ("yc", "position", "m", "cluster origin, north"),
    ("zc", "position", "m", "cluster origin, up"),
)

LINE2_4DOF = Builtin(
    name="line2_4dof",
    n=2,
    summary="2 4-DOF robots (x, y, z, yaw: blimps, AUVs, multirotors) as a 3-D line",
    doc=_LINE2_3D_DOC.format(kind="4-DOF (x, y, z, yaw)",
                             rel="phi_i = yaw_i - yawc, wrapped to (-pi, pi]."),
    singularities=_LINE2_3D_SINGULAR,
    variables=(
        *_POS3[:2], ("zc", "position", "m", "midpoint, up"),
        ("yawc", "orientation", "rad", "yaw of the direction from robot 2 to robot 1"),
        ("pitchc", "orientation", "rad", "pitch of that direction (positive: robot 1 lower)"),
        *_rel_variables(2, False),
        ("d", "shape", "m", "half the distance between the robots"),
    ),
    sympy_definition=lambda: _line2_3d(False),
    m=4, p=3, r=1, robot_names=ROBOT_4DOF,
)

LINE2_6DOF = Builtin(
    name="line2_6dof",
    n=2,
    summary="2 6-DOF robots (aircraft, spacecraft) as a 3-D line",
    doc=_LINE2_3D_DOC.format(
        kind="6-DOF (x, y, z, roll, pitch, yaw)",
        rel="rel_roll_i, rel_pitch_i, rel_yaw_i: the roll, pitch and yaw of R_c^T R_i\n"
            "(robot i's attitude seen from the cluster frame)."),
    singularities=(*_LINE2_3D_SINGULAR,
                   "rel_pitch_i = +-90 deg: robot i's relative roll and yaw are not separable"
                   " (J undefined)",
                   "a robot's own pitch = +-90 deg: its roll and yaw are not separable "
                   "(J^-1 undefined)"),
    variables=(
        *_POS3[:2], ("zc", "position", "m", "midpoint, up"),
        ("yawc", "orientation", "rad", "yaw of the direction from robot 2 to robot 1"),
        ("pitchc", "orientation", "rad", "pitch of that direction (positive: robot 1 lower)"),
        *_rel_variables(2, True),
        ("d", "shape", "m", "half the distance between the robots"),
    ),
    sympy_definition=lambda: _line2_3d(True),
    m=6, p=3, r=3, robot_names=ROBOT_6DOF, cse=None,
)


def _triangle3_3d(six: bool):
    import sympy as sp

    from clusterspace.kinematics.symbolic import rotation_zyx

    m = 6 if six else 4
    R = _robot_symbols_3d(3, ROBOT_6DOF if six else ROBOT_4DOF)
    r1, r2, r3 = _blocks(R, m)
    c = [(r1[k] + r2[k] + r3[k]) / 3 for k in range(3)]
    v = sp.Matrix([r1[k] - c[k] for k in range(3)])  # centroid to robot 1
    u2 = sp.Matrix([r2[k] - r1[k] for k in range(3)])
    u3 = sp.Matrix([r3[k] - r1[k] for k in range(3)])
    nrm = u2.cross(u3)  # the plane's normal, |nrm| = twice the area
    vlen = sp.sqrt(v.dot(v))
    nlen = sp.sqrt(nrm.dot(nrm))
    yawc_f = sp.atan2(v[1], v[0])
    pitchc_f = sp.atan2(-v[2], sp.sqrt(v[0] ** 2 + v[1] ** 2))
    # y_c = z_c x x_c; rollc = atan2(y_c[z], z_c[z]), common positive factors dropped
    rollc_f = sp.atan2((nrm[0] * v[1] - nrm[1] * v[0]) / vlen, nrm[2])
    fwd = [*c, yawc_f, pitchc_f, rollc_f]
    if six:
        # x_c = v / |v|, z_c = n / |n|, y_c = z_c x x_c = (n x v) / (|n| |v|)
        for rb in (r1, r2, r3):
            fwd += _relative_6dof(v, nrm.cross(v), nrm, vlen, nlen * vlen, nlen, rb)
    else:
        fwd += [rb[3] - yawc_f for rb in (r1, r2, r3)]
    fwd += [sp.sqrt(u2.dot(u2)), sp.sqrt(u3.dot(u3)), sp.atan2(nlen, u2.dot(u3))]
    names = ("xc yc zc yawc pitchc rollc "
             + (" ".join(_rel_names(3)) if six else "phi1 phi2 phi3") + " p q beta")
    C = _cluster_symbols(names)
    xc, yc, zc, yawc, pitchc, rollc = C[:6]
    p, q, beta = C[-3:]
    # the triangle in its own frame, as triangle3 with thc = 0
    rr = sp.sqrt(p**2 + q**2 + 2 * p * q * sp.cos(beta))  # 3 |r1 - c|
    a2 = sp.atan2(q * sp.sin(beta), p + q * sp.cos(beta))
    s1 = sp.Matrix([rr / 3, 0, 0])
    s2 = s1 - p * sp.Matrix([sp.cos(a2), -sp.sin(a2), 0])
    s3 = s1 - q * sp.Matrix([sp.cos(beta - a2), sp.sin(beta - a2), 0])
    Rc = rotation_zyx(yawc, pitchc, rollc)
    cvec = sp.Matrix([xc, yc, zc])
    inv = []
    for i, s in enumerate((s1, s2, s3)):
        inv += list(cvec + Rc * s)
        if six:
            inv += _robot_6dof(Rc, C[6 + 3 * i : 9 + 3 * i])
        else:
            inv.append(yawc + C[6 + i])
    return R, fwd, inv


_TRIANGLE3_3D_DOC = (
    "Three {kind} robots as a triangle in 3-D (world ENU, body REP-103).\n"
    "Frame {{C}} at the centroid c: x_c = unit(r1 - c), z_c = unit((r2 - r1) x (r3 - r1)),\n"
    "y_c = z_c x x_c; R_c = [x_c y_c z_c] = Rz(yawc) Ry(pitchc) Rx(rollc).\n"
    "p = |r1 - r2|, q = |r1 - r3|, beta = the angle at robot 1 between r2 - r1 and r3 - r1,\n"
    "in (0, pi): the frame carries the mirror image (a planar triangle3 with beta < 0 is\n"
    "this one rolled by pi). In the horizontal plane with planar beta > 0 it is triangle3.\n"
    "{rel}"
)
_TRIANGLE3_3D_SINGULAR = (
    "beta = 0 or pi, p = 0 or q = 0: a degenerate triangle (robots in a line or two "
    "coinciding; the plane and rollc are undefined)",
    "robot 1 at the centroid (p = q and beta = pi, within the line case): yawc undefined",
    "pitchc = +-90 deg: x_c vertical (yawc and rollc not separable; J^-1 loses rank)",
)
_TRIANGLE_SHAPE = (
    ("p", "shape", "m", "side length robot 1 to robot 2"),
    ("q", "shape", "m", "side length robot 1 to robot 3"),
    ("beta", "shape", "rad", "angle at robot 1 between sides 1-2 and 1-3, in (0, pi)"),
)
_TRIANGLE_FRAME = (
    ("xc", "position", "m", "centroid, east"),
    ("yc", "position", "m", "centroid, north"),
    ("zc", "position", "m", "centroid, up"),
    ("yawc", "orientation", "rad", "yaw of the cluster frame (of x_c, centroid to robot 1)"),
    ("pitchc", "orientation", "rad", "pitch of the cluster frame (positive: robot 1 lower)"),
    ("rollc", "orientation", "rad", "roll of the cluster frame about x_c"),
)

TRIANGLE3_4DOF = Builtin(
    name="triangle3_4dof",
    n=3,
    summary="3 4-DOF robots (x, y, z, yaw) as a 3-D triangle (p, q, beta)",
    doc=_TRIANGLE3_3D_DOC.format(kind="4-DOF (x, y, z, yaw)",
                                 rel="phi_i = yaw_i - yawc, wrapped to (-pi, pi]."),
    singularities=_TRIANGLE3_3D_SINGULAR,
    variables=(*_TRIANGLE_FRAME, *_rel_variables(3, False), *_TRIANGLE_SHAPE),
    sympy_definition=lambda: _triangle3_3d(False),
    m=4, p=3, r=1, robot_names=ROBOT_4DOF,
)

TRIANGLE3_6DOF = Builtin(
    name="triangle3_6dof",
    n=3,
    summary="3 6-DOF robots (aircraft, spacecraft) as a 3-D triangle (p, q, beta)",
    doc=_TRIANGLE3_3D_DOC.format(
        kind="6-DOF (x, y, z, roll, pitch, yaw)",
        rel="rel_roll_i, rel_pitch_i, rel_yaw_i: the roll, pitch and yaw of R_c^T R_i\n"
            "(robot i's attitude seen from the cluster frame)."),
    singularities=(*_TRIANGLE3_3D_SINGULAR,
                   "rel_pitch_i = +-90 deg: robot i's relative roll and yaw are not separable"
                   " (J undefined)",
                   "a robot's own pitch = +-90 deg: its roll and yaw are not separable "
                   "(J^-1 undefined)"),
    variables=(*_TRIANGLE_FRAME, *_rel_variables(3, True), *_TRIANGLE_SHAPE),
    sympy_definition=lambda: _triangle3_3d(True),
    m=6, p=3, r=3, robot_names=ROBOT_6DOF, cse=None,
)

BUILTINS: dict[str, Builtin] = {
    b.name: b for b in (LINE2, LINE3, TRIANGLE3, TRIANGLE3_SKEW, CROSS4, LINE2_4DOF,
                        LINE2_6DOF, TRIANGLE3_4DOF, TRIANGLE3_6DOF)
}

_PLANAR_SUMMARY = "any n >= 2 planar robots: centroid frame, O(n) maps (parameter n)"
_SPATIAL_SUMMARY = "any n >= 3 4-DOF robots (x, y, z, yaw) in 3-D: O(n) maps (parameter n)"
_PARAMETERISED = {"planar": (PlanarCluster, _PLANAR_SUMMARY),
                  "spatial": (SpatialCluster, _SPATIAL_SUMMARY)}


# clusters that other modules of this layer register (the composite of
# clusterspace.kinematics.composite, which imports this module): name -> (factory, summary)
def _triangle3_redundant(**params: Any) -> Cluster:
    from clusterspace.kinematics.redundant import redundant_triangle

    return redundant_triangle(**params)


_REGISTERED: dict[str, tuple[Callable[..., Cluster], str]] = {
    "triangle3_redundant": (
        _triangle3_redundant,
        "3 planar robots as a triangle by 3 sides and 3 angles (12 variables, 9 DOF): "
        "regular where triangle3 is singular (parameter weights)"),
}


def register_cluster(name: str, factory: Callable[..., Cluster], summary: str) -> None:
    """Make ``cluster(name, convention=..., **params)`` call ``factory(convention=...,
    **params)``, and list ``name`` with ``summary`` among the built-ins."""
    _REGISTERED[name] = (factory, summary)


def cluster_names() -> tuple[str, ...]:
    """Names of the built-in clusters.

    Examples
    --------
    >>> import clusterspace as cs
    >>> cs.cluster_names()  # doctest: +NORMALIZE_WHITESPACE
    ('line2', 'line3', 'triangle3', 'triangle3_skew', 'cross4', 'line2_4dof', 'line2_6dof',
     'triangle3_4dof', 'triangle3_6dof', 'planar', 'spatial', 'triangle3_redundant',
     'composite')
    """
    return (*BUILTINS, *_PARAMETERISED, *_REGISTERED)


def cluster_summaries() -> dict[str, str]:
    """One line per built-in cluster."""
    return {**{k: b.summary for k, b in BUILTINS.items()},
            **{k: summary for k, (_, summary) in _PARAMETERISED.items()},
            **{k: summary for k, (_, summary) in _REGISTERED.items()}}


_CACHE: dict[tuple[str, str], Cluster] = {}


def _load_generated(b: Builtin, convention: str) -> Cluster:
    from clusterspace.kinematics.symbolic import GeneratedCluster, robot_variables

    mod = importlib.import_module(f"clusterspace.kinematics._generated.{b.name}")
    kernels = {k: getattr(mod, k) for k in dir(mod) if k.endswith(("1", "n"))}
    return GeneratedCluster(
        b.name, robot_variables(b.robot_var_names(), b.m, b.p), b.cluster_variables(), kernels,
        n=b.n, m=b.m, p=b.p, r=b.r, doc=b.doc, singularities=b.singularities,
        convention=convention,
    )


def cluster(name: str, *, convention: str = "enu", **params: Any) -> Cluster:
    """A built-in cluster by name.

    Parameters
    ----------
    name : str
        One of :func:`cluster_names`, or ``"NAME[perm]"``: that cluster applied to the robots
        in another order (``"triangle3[213]"``: real robot 2 plays robot 1 and real robot 1
        plays robot 2; see :class:`~clusterspace.kinematics.cluster.RelabelledCluster`).
    convention : {"enu", "compass"}
        Angle convention of inputs and outputs (ENU / REP-103 by default).
    **params
        Parameters of parameterised clusters: ``n`` for ``planar`` and ``spatial``; ``parts``
        for ``composite`` (the tree given to :func:`~clusterspace.kinematics.compose`).

    Returns
    -------
    Cluster

    Raises
    ------
    ValueError
        Unknown name, or parameters the cluster does not take.

    Examples
    --------
    >>> import clusterspace as cs
    >>> cl = cs.cluster("triangle3")
    >>> cl.cluster_vars
    ('xc', 'yc', 'thc', 'phi1', 'phi2', 'phi3', 'p', 'q', 'beta')
    >>> cs.cluster("planar", n=10).size
    30
    """
    if name in _REGISTERED:
        return _REGISTERED[name][0](convention=convention, **params)
    if name in _PARAMETERISED:
        unknown = set(params) - {"n"}
        if unknown or "n" not in params:
            raise ValueError(
                f"{name}: expected the parameter n (number of robots), got {sorted(params)}"
            )
        return _PARAMETERISED[name][0](params["n"], convention=convention)
    if name.endswith("]") and "[" in name:
        base, perm = name[:-1].split("[", 1)
        if not perm.isdigit():
            raise ValueError(f"cluster {name!r}: expected robot numbers in the brackets, "
                             "for example 'triangle3[213]'")
        return RelabelledCluster(cluster(base, convention=convention, **params),
                                 [int(c) for c in perm])
    if name not in BUILTINS:
        raise ValueError(f"unknown cluster {name!r}; expected one of {list(cluster_names())}"
                         " or NAME[perm] (robots relabelled, for example 'triangle3[213]')")
    if params:
        raise ValueError(f"{name}: takes no parameters, got {sorted(params)}")
    key = (name, convention)
    if key not in _CACHE:
        _CACHE[key] = _load_generated(BUILTINS[name], convention)
    return _CACHE[key]


def generated_source(name: str) -> str:
    """Generate (with sympy) the numeric source of a built-in, as stored in ``_generated``."""
    from clusterspace.kinematics.symbolic import analyse_definition

    args = BUILTINS[name].define_args()
    spec, *_ = analyse_definition(
        args["name"], args["robot_vars"], args["cluster_vars"], args["inverse"],
        args["m"], args["p"], args["r"], args["cse_optimizations"],
    )
    return spec.source


def stored_source(name: str) -> str:
    """The stored generated source of a built-in."""
    return (_GENERATED / f"{name}.py").read_text()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regenerate or check the built-in kernels.")
    parser.add_argument("--write", action="store_true", help="write _generated/*.py")
    args = parser.parse_args(argv)
    stale = []
    for name in BUILTINS:
        src = generated_source(name)
        path = _GENERATED / f"{name}.py"
        if args.write:
            path.write_text(src)
            print(f"wrote {path}")
        elif not path.exists() or path.read_text() != src:
            stale.append(name)
    if stale:
        print("stale generated kernels: " + ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
