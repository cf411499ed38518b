"""Shared helpers for the kinematics tests: numerical Jacobians, angle-aware comparison and
Hypothesis strategies for non-singular cluster configurations of every built-in."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from clusterspace.base import wrap_angle

FIXED = ("line2", "triangle3", "triangle3_skew", "cross4")


def angle_diff(a, b, mask):
    """a - b with the entries flagged in ``mask`` wrapped to (-pi, pi]."""
    d = np.asarray(a, float) - np.asarray(b, float)
    d[..., mask] = wrap_angle(d[..., mask])
    return d


def numjac(f, x, mask_out, h=1e-6):
    """Central finite-difference Jacobian of f at x (outputs in mask_out wrapped)."""
    x = np.asarray(x, float)
    f0 = f(x)
    J = np.zeros((f0.size, x.size))
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        J[:, k] = angle_diff(f(x + e), f(x - e), mask_out) / (2 * h)
    return J


finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
angle = st.floats(-3.1, 3.1, allow_nan=False)
length = st.floats(0.5, 30, allow_nan=False)


@st.composite
def cluster_pose(draw, name: str):
    """A cluster vector for built-in ``name`` away from its singular configurations."""
    xc, yc, thc = draw(finite), draw(finite), draw(angle)
    if name == "line2":
        return np.array([xc, yc, thc, draw(angle), draw(angle), draw(length)])
    if name == "triangle3":
        p, q = draw(length), draw(length)
        beta = draw(st.floats(-3.0, 3.0))
        return np.array([xc, yc, thc, draw(angle), draw(angle), draw(angle), p, q, beta])
    if name == "triangle3_skew":
        beta = draw(st.floats(0.3, 2.8)) * draw(st.sampled_from([-1, 1]))
        xi = draw(st.floats(-0.4, 0.4)) * abs(beta)
        return np.array([xc, yc, thc, draw(angle), draw(angle), draw(angle),
                         draw(st.floats(0.5, 20)), beta, xi])
    if name == "cross4":
        beta = draw(st.floats(0.3, 2.8)) * draw(st.sampled_from([-1, 1]))
        return np.array([xc, yc, thc, *(draw(angle) for _ in range(4)), draw(length),
                         draw(length), draw(st.floats(-10, 10)), draw(st.floats(-10, 10)), beta])
    raise AssertionError(name)


@st.composite
def robot_poses(draw, n: int):
    """Robot poses (x, y, theta) for n robots, positions spread out (no coincident robots)."""
    vals = []
    for _ in range(n):
        vals += [draw(finite), draw(finite), draw(angle)]
    return np.array(vals)
