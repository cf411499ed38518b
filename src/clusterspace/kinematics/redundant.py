"""Redundant (non-minimal) shape variables: a triangle by its three sides *and* its three angles.

A minimal cluster has as many cluster variables as robot DOF (``cluster_size = size = n m``)
and a square Jacobian. A *redundant* cluster describes the shape by more variables than its
shape DOF: here the triangle of three planar robots by its side lengths ``a, b, c`` and its
signed interior angles ``alpha1, alpha2, alpha3`` (6 shape variables for 3 shape DOF), so the
cluster map ``J = dC/dR`` is ``k x nm = 12 x 9``. docs/redundant-shapes.md has the decisions.

=================================  ====================================================
method                             meaning
=================================  ====================================================
``forward(R)``                     KIN, ``(..., 9) -> (..., 12)``
``jacobian(R)``                    ``J = dC/dR``, ``(..., 12, 9)``, analytic
``inverse(C)``                     robot poses of the W-nearest consistent shape (exact on
                                   consistent ``C``): Gauss-Newton from a closed form
``project(C)``                     ``forward(inverse(C))``: the setpoint on the manifold
``inverse_jacobian(C)``            the W-weighted pseudo-inverse ``(J^T W J)^-1 J^T W``,
                                   ``(..., 9, 12)``, at the projected configuration
``condition(C)``                   2-norm condition number of that pseudo-inverse; with the
                                   default unit weights ``sigma_max / sigma_min`` of J
``project_setpoint(C, dC)``        what the controller applies to every setpoint
=================================  ====================================================

Why the redundancy removes ``triangle3``'s singularity: ``triangle3`` is singular where robot 1
is at the centroid (``p = q``, ``beta = pi``), because its orientation points from the centroid
at robot 1 and its shape is measured at robot 1. Here the orientation ``thc`` is the normal of
the base, side 2-3 (defined unless robots 2 and 3 coincide), and the shape is measured at every
vertex. Side lengths alone lose rank on every straight line (moving a robot off the line
changes no side length to first order); angles alone have no scale; together J has full rank
unless two robots coincide.

Examples
--------
>>> import numpy as np, clusterspace as cs
>>> tri, red = cs.cluster("triangle3"), cs.cluster("triangle3_redundant")
>>> R = tri.inverse([0, 0, 0, 0, 0, 0, 10, 10, np.pi - 1e-4])  # robot 1 near the centroid
>>> red.jacobian(R).shape, red.inverse_jacobian(red.forward(R)).shape
((12, 9), (9, 12))
>>> bool(tri.condition(tri.forward(R)) > 1e4), bool(red.condition(red.forward(R)) < 100)
(True, True)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import SingularConfigurationError, as_vector_batch, wrap_angle_array
from clusterspace.kinematics.cluster import _SINGULAR_COND, Cluster, Variable, _check_finite
from clusterspace.kinematics.symbolic import ConvergenceError, robot_variables

__all__ = ["REDUNDANT_TRIANGLE_VARIABLES", "RedundantTriangle"]

_V = Variable
#: The cluster variables of ``triangle3_redundant``, in cluster-vector order.
REDUNDANT_TRIANGLE_VARIABLES: tuple[Variable, ...] = (
    _V("xc", "position", "m", "same", "centroid, east"),
    _V("yc", "position", "m", "same", "centroid, north"),
    _V("thc", "orientation", "rad", "heading",
       "normal of the base (side 2-3): direction of r2 - r3 turned by -90 deg"),
    _V("phi1", "relative", "rad", "negate", "heading of robot 1 minus thc"),
    _V("phi2", "relative", "rad", "negate", "heading of robot 2 minus thc"),
    _V("phi3", "relative", "rad", "negate", "heading of robot 3 minus thc"),
    _V("a", "shape", "m", "same", "side length robot 2 to robot 3 (opposite robot 1)"),
    _V("b", "shape", "m", "same", "side length robot 3 to robot 1 (opposite robot 2)"),
    _V("c", "shape", "m", "same", "side length robot 1 to robot 2 (opposite robot 3)"),
    _V("alpha1", "shape", "rad", "negate",
       "signed angle at robot 1 from side 1-2 to side 1-3 (triangle3's beta)"),
    _V("alpha2", "shape", "rad", "negate", "signed angle at robot 2 from side 2-3 to side 2-1"),
    _V("alpha3", "shape", "rad", "negate", "signed angle at robot 3 from side 3-1 to side 3-2"),
)

_DOC = (
    "Three planar robots as a triangle with redundant shape variables: its three side lengths\n"
    "(a, b, c) and its three signed interior angles (alpha1..3), 12 cluster variables for 9\n"
    "DOF. Frame {C} at the centroid; thc is the normal of the base (side 2-3), pointing to\n"
    "robot 1's side when the robots are counter-clockwise (alpha_i > 0): for p = q it is\n"
    "triangle3's thc. Consistent shapes satisfy a^2 = b^2 + c^2 - 2 b c cos(alpha1) (and\n"
    "cyclically), alpha1 + alpha2 + alpha3 = pi (mod 2 pi, all of one sign). J is 12 x 9;\n"
    "J^-1 is the W-weighted pseudo-inverse (J^T W J)^-1 J^T W; setpoints are projected onto\n"
    "the W-nearest consistent shape (docs/redundant-shapes.md)."
)
_SINGULARITIES = (
    "two robots coincide (a side length 0: its angles and, for robots 2 and 3, thc undefined)",
    "none else: robot 1 at the centroid (triangle3's singular line p = q, beta = pi) is regular",
)

# cluster-vector indices
_XC, _YC, _THC = 0, 1, 2
_A, _B, _C = 6, 7, 8
_AL1, _AL2, _AL3 = 9, 10, 11


# Edge k runs from vertex _TAIL[k] to vertex _HEAD[k]: the sides a (2 -> 3), b (3 -> 1) and
# c (1 -> 2). The angle at vertex v is arg(edge out of v, reversed next) - arg(...): at robot 1
# from side 1-2 (edge c) to side 1-3 (edge b reversed), and cyclically.
_TAIL = np.array([1, 2, 0])
_HEAD = np.array([2, 0, 1])


def _points(R: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Positions ``(..., 3, 2)`` and headings ``(..., 3)`` of the robots."""
    r = R.reshape(*R.shape[:-1], 3, 3)
    return r[..., :2], r[..., 2]


def triangle_forward(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """KIN of ``triangle3_redundant`` in ENU, on ``(..., 9)`` robot poses: ``(..., 12)``,
    angles wrapped to (-pi, pi]. NaN where a side length is 0 and atan2 has no direction."""
    P, th = _points(R)
    E = P[..., _HEAD, :] - P[..., _TAIL, :]  # edges a, b, c
    out = np.empty(R.shape[:-1] + (12,))
    out[..., 0:2] = P.mean(axis=-2)
    # thc: the base's direction r2 - r3 = -edge a, turned by -90 deg
    thc = np.arctan2(E[..., 0, 0], -E[..., 0, 1])
    out[..., _THC] = thc
    out[..., 3:6] = th - thc[..., None]
    out[..., 6:9] = np.sqrt((E * E).sum(axis=-1))
    # angle at vertex i: from the edge leaving it (u) to the reversed edge arriving (w)
    u = E[..., [2, 0, 1], :]   # at 1: c (1 -> 2); at 2: a (2 -> 3); at 3: b (3 -> 1)
    w = -E[..., [1, 2, 0], :]  # at 1: -b (1 -> 3); at 2: -c (2 -> 1); at 3: -a (3 -> 2)
    out[..., 9:12] = np.arctan2(u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0],
                                (u * w).sum(axis=-1))
    ang = [2, 3, 4, 5, 9, 10, 11]
    out[..., ang] = wrap_angle_array(out[..., ang])
    return out


def triangle_jacobian(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Analytic ``J = dC/dR`` of ``triangle3_redundant`` in ENU: ``(..., 12, 9)``; non-finite
    where two robots coincide."""
    P, _ = _points(R)
    E = P[..., _HEAD, :] - P[..., _TAIL, :]
    sq = (E * E).sum(axis=-1)[..., None]
    unit = E / np.sqrt(sq)                       # d|e|/d(head), per edge
    perp = np.stack([-E[..., 1], E[..., 0]], axis=-1) / sq  # d arg(e)/d(head), per edge
    J = np.zeros(R.shape[:-1] + (12, 3, 3))      # rows x robots x (x, y, th)
    J[..., 0, :, 0] = 1.0 / 3.0
    J[..., 1, :, 1] = 1.0 / 3.0
    # thc = arg(-e_a) - pi/2: d/d(head of a = robot 3) = perp_a, d/d(tail = robot 2) = -perp_a
    J[..., _THC, 2, :2] = perp[..., 0, :]
    J[..., _THC, 1, :2] = -perp[..., 0, :]
    for i in range(3):  # phi_i = th_i - thc
        J[..., 3 + i, :, :] = -J[..., _THC, :, :]
        J[..., 3 + i, i, 2] = 1.0
    for k in range(3):  # side lengths
        J[..., 6 + k, _HEAD[k], :2] = unit[..., k, :]
        J[..., 6 + k, _TAIL[k], :2] = -unit[..., k, :]
    # alpha at vertex v = arg(w) - arg(u), u the edge leaving v, w the edge arriving, reversed
    # (the same direction as that edge, so the same perp); each edge's ends move its arg
    for v, (eu, ew) in enumerate(((2, 1), (0, 2), (1, 0))):
        row = 9 + v
        J[..., row, _HEAD[ew], :2] += perp[..., ew, :]
        J[..., row, _TAIL[ew], :2] -= perp[..., ew, :]
        J[..., row, _HEAD[eu], :2] -= perp[..., eu, :]
        J[..., row, _TAIL[eu], :2] += perp[..., eu, :]
    return J.reshape(R.shape[:-1] + (12, 9))


def _closed_form_guess(C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Robot poses from the cluster variables by a closed form (exact on consistent ``C``):
    robots 2 and 3 from the base (a, thc), robot 1 above the base's midpoint by the mean of its
    positions seen from robots 2 and 3 (``c``, ``alpha2`` and ``b``, ``alpha3``)."""
    thc = C[..., _THC]
    a, b, c = C[..., _A], C[..., _B], C[..., _C]
    al2, al3 = C[..., _AL2], C[..., _AL3]
    en = np.stack([np.cos(thc), np.sin(thc)], axis=-1)   # base normal
    et = np.stack([-np.sin(thc), np.cos(thc)], axis=-1)  # along the base, r3 -> r2
    s = 0.5 * ((a / 2 - c * np.cos(al2)) + (-a / 2 + b * np.cos(al3)))
    h = 0.5 * (c * np.sin(al2) + b * np.sin(al3))
    rel1 = s[..., None] * et + h[..., None] * en  # robot 1 from the base's midpoint
    M = C[..., 0:2] - rel1 / 3.0  # the centroid is the midpoint + rel1 / 3
    R = np.empty(C.shape[:-1] + (9,))
    R[..., 0:2] = M + rel1
    R[..., 3:5] = M + (a / 2)[..., None] * et
    R[..., 6:8] = M - (a / 2)[..., None] * et
    R[..., [2, 5, 8]] = thc[..., None] + C[..., 3:6]
    return R


class RedundantTriangle(Cluster):
    """``triangle3_redundant``: three planar robots, shape by three sides and three angles.

    Parameters
    ----------
    weights : mapping of str to float, optional
        Weight ``w_j > 0`` of cluster variable ``j`` in the weighted least squares of the
        inverse map, the projection and the pseudo-inverse (``W = diag(w)``); 1 for every
        variable not named. Units: 1/m^2 for lengths, 1/rad^2 for angles.
    convention : {"enu", "compass"}
    tol : float
        Gauss-Newton stops when the robot-space step is below ``tol`` (m and rad).
    max_iter : int
        Gauss-Newton iterations before :class:`ConvergenceError`.

    Notes
    -----
    ``size`` is the robot vector's length (9), ``cluster_size`` the cluster vector's (12).
    """

    redundant = True

    def __init__(self, weights: Mapping[str, float] | None = None, *, convention: str = "enu",
                 tol: float = 1e-10, max_iter: int = 100) -> None:
        super().__init__(
            "triangle3_redundant",
            robot_variables([f"{a}{i}" for i in (1, 2, 3) for a in ("x", "y", "th")], 3, 2),
            REDUNDANT_TRIANGLE_VARIABLES, n=3, m=3, p=2, r=1, doc=_DOC,
            singularities=_SINGULARITIES, convention=convention)
        w = np.ones(self.cluster_size)
        for name, v in dict(weights or {}).items():
            j = self.index(name)  # raises naming the variable
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"weights[{name!r}]: expected a number, got {v!r}") from None
            if not (fv > 0 and math.isfinite(fv)):
                raise ValueError(f"weights[{name!r}]: expected a finite number > 0, got {v!r}")
            w[j] = fv
        self.weights = w
        self.weights.setflags(write=False)
        self.tol, self.max_iter = float(tol), int(max_iter)

    # ------------------------------------------------------------------ helpers
    def _c_arg(self, C: ArrayLike, name: str) -> NDArray[np.float64]:
        return self._c_in(as_vector_batch(C, self.cluster_size, name))

    def _r_arg(self, R: ArrayLike, name: str) -> NDArray[np.float64]:
        return self._r_in(as_vector_batch(R, self.size, name))

    def _c_diff(self, C1: NDArray, C0: NDArray) -> NDArray:
        d = C1 - C0
        mask = self._c_angles
        d[..., mask] = wrap_angle_array(d[..., mask])
        return d

    def _jac(self, R: NDArray) -> NDArray:
        with np.errstate(all="ignore"):
            J = triangle_jacobian(R)
        return _check_finite(J, "J", self.name, matrix=True)

    def _pinv(self, J: NDArray) -> NDArray:
        """``(J^T W J)^-1 J^T W`` (..., 9, 12); non-finite where J^T W J is singular."""
        JtW = np.swapaxes(J, -1, -2) * self.weights
        with np.errstate(all="ignore"):
            try:
                return np.linalg.solve(JtW @ J, JtW)
            except np.linalg.LinAlgError:
                return np.full(JtW.shape, np.nan)

    def _check_sides(self, C: NDArray, what: str) -> None:
        for j, name in ((_A, "a"), (_B, "b"), (_C, "c")):
            if not (C[..., j] > 0).all():
                # 0 is two robots on top of each other (a singular configuration), < 0 a typo
                err = (SingularConfigurationError if (C[..., j] >= 0).all() else ValueError)
                raise err(f"{self.name}: {what}[{name!r}]: expected a side length > 0, "
                          f"got {C[..., j].min()!r}")

    def _solve(self, C: NDArray, guess: NDArray | None) -> NDArray:
        """ENU robot poses minimising ``|C - KIN(R)|_W`` (angles wrapped), Gauss-Newton."""
        R = _closed_form_guess(C) if guess is None else np.array(guess, dtype=float)
        R = np.broadcast_to(R, C.shape[:-1] + (9,)).copy()
        for _ in range(self.max_iter):
            with np.errstate(all="ignore"):
                res = self._c_diff(C, triangle_forward(R))
                step = np.einsum("...ij,...j->...i", self._pinv(triangle_jacobian(R)), res)
            if not np.isfinite(step).all():
                raise SingularConfigurationError(
                    f"{self.name}: INVKIN reached a configuration with two robots on top of "
                    "each other; use condition(C) to monitor and keep away from it")
            R += step
            if np.abs(step).max(initial=0.0) <= self.tol * (1.0 + np.abs(R).max(initial=0.0)):
                break
        else:
            raise ConvergenceError(f"{self.name}: INVKIN (Gauss-Newton) did not converge in "
                                   f"{self.max_iter} iterations")
        R[..., self._r_angles] = wrap_angle_array(R[..., self._r_angles])
        return R

    # ------------------------------------------------------------------ public API
    def forward(self, R: ArrayLike) -> NDArray[np.float64]:
        """KIN: cluster pose ``(..., 12)`` from robot poses ``(..., 9)``; angles wrapped.

        At a pose with two robots on top of each other the undefined angles follow numpy's
        ``atan2(0, 0) = 0``.
        """
        R = self._r_arg(R, "R")
        with np.errstate(all="ignore"):
            C = triangle_forward(R)
        return self._c_out(np.nan_to_num(C, nan=0.0))

    def inverse(self, C: ArrayLike, guess: ArrayLike | None = None) -> NDArray[np.float64]:
        """INVKIN: robot poses ``(..., 9)`` whose cluster pose is nearest ``C`` in the
        W-weighted norm (angle differences wrapped). Exact for consistent ``C``.

        Parameters
        ----------
        C : array_like, shape (..., 12)
        guess : array_like, shape (..., 9), optional
            Starting robot poses for Gauss-Newton (default: the closed form from the base,
            exact on consistent ``C``).

        Raises
        ------
        ValueError
            Wrong shape, non-finite values, a side length ``<= 0``; ``ConvergenceError``.
        """
        Ce = self._c_arg(C, "C")
        self._check_sides(Ce, "C")
        g = None if guess is None else self._r_arg(guess, "guess")
        return self._r_out(self._solve(Ce, g))

    def project(self, C: ArrayLike) -> NDArray[np.float64]:
        """The consistent cluster pose nearest ``C`` in the W-weighted norm: KIN(INVKIN(C)).

        Examples
        --------
        >>> import numpy as np, clusterspace as cs
        >>> red = cs.cluster("triangle3_redundant")
        >>> C = red.forward(cs.cluster("triangle3").inverse([0, 0, 0, 0, 0, 0, 8, 8, 1.0]))
        >>> bool(np.allclose(red.project(C), C))
        True
        >>> bad = C.copy(); bad[9] += 0.3                    # alpha1 alone: inconsistent
        >>> fixed = red.project(bad)
        >>> bool(abs(fixed[9] + fixed[10] + fixed[11] - np.pi) < 1e-9)
        True
        """
        return self.forward(self.inverse(C))

    def inconsistency(self, C: ArrayLike) -> NDArray[np.float64] | float:
        """``|C - project(C)|_W``: 0 on consistent shapes."""
        Ce = self._c_arg(C, "C")
        self._check_sides(Ce, "C")
        d = self._c_diff(Ce, triangle_forward(self._solve(Ce, None)))
        out = np.sqrt(np.sum(self.weights * d * d, axis=-1))
        return float(out) if out.ndim == 0 else out

    def project_setpoint(self, C_des: ArrayLike, dC_des: ArrayLike | None
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """A desired pose and velocity made consistent: the pose projected
        (:meth:`project`), the velocity onto the manifold's tangent there (``J J^+ dC``).

        :class:`~clusterspace.control.ClusterController` calls it on every setpoint of a
        redundant cluster before the law. A setpoint with NaN (no input) or a side length
        ``<= 0`` passes unchanged: the controller's input check and the error name it.
        """
        C = np.asarray(C_des, dtype=float)
        if C.shape != (self.cluster_size,) or not np.isfinite(C).all() or not (
                C[[_A, _B, _C]] > 0).all():
            return C_des, dC_des
        try:
            R = self._solve(self._c_in(C), None)  # ENU robot poses
        except (SingularConfigurationError, ConvergenceError):
            return C_des, dC_des
        Cp = self._c_out(triangle_forward(R))
        if dC_des is None:
            return Cp, None
        dC = np.asarray(dC_des, dtype=float)
        if dC.shape != (self.cluster_size,) or not np.isfinite(dC).all():
            return Cp, dC_des
        J = triangle_jacobian(R)
        slope = 1.0 if self._conv is None else self._conv.c_slope
        return Cp, slope * (J @ (self._pinv(J) @ (slope * dC)))

    def jacobian(self, R: ArrayLike) -> NDArray[np.float64]:
        """``J = dC/dR``, shape ``(..., 12, 9)`` (analytic).

        Raises
        ------
        SingularConfigurationError
            Where two robots coincide.
        """
        J = self._jac(self._r_arg(R, "R"))
        if self._conv is not None:
            J = self._conv.c_slope[:, None] * J * self._conv.r_slope
        return J

    def inverse_jacobian(self, C: ArrayLike) -> NDArray[np.float64]:
        """The W-weighted pseudo-inverse ``J^+ = (J^T W J)^-1 J^T W`` at the configuration
        ``INVKIN(C)``, shape ``(..., 9, 12)``: ``dR = J^+ dC`` is the robot velocity whose
        cluster velocity is nearest ``dC`` in the W-norm (exactly ``dC`` when ``dC`` is
        consistent, ``J J^+ dC = dC``)."""
        Ce = self._c_arg(C, "C")
        self._check_sides(Ce, "C")
        try:
            R = self._solve(Ce, None)
        except ConvergenceError as exc:  # a controller then commands zero, never raises
            raise SingularConfigurationError(f"{self.name}: J^+ is undefined: {exc}") from exc
        P = self._pinv(self._jac(R))
        _check_finite(P, "J^+", self.name, matrix=True)
        if self._conv is not None:
            P = self._conv.r_slope[:, None] * P * self._conv.c_slope
        return P

    def cluster_velocity(self, R: ArrayLike, dR: ArrayLike) -> NDArray[np.float64]:
        """``J(R) dR``, shape ``(..., 12)``."""
        J = self.jacobian(R)
        return np.einsum("...ij,...j->...i", J, as_vector_batch(dR, self.size, "dR"))

    def robot_velocity(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """``J^+(C) dC``, shape ``(..., 9)``."""
        P = self.inverse_jacobian(C)
        return np.einsum("...ij,...j->...i", P, as_vector_batch(dC, self.cluster_size, "dC"))

    def condition(self, C: ArrayLike) -> NDArray[np.float64] | float:
        """2-norm condition number of the pseudo-inverse ``J^+(C)`` (what the controller's
        guard sees); with the default unit weights ``sigma_max(J) / sigma_min(J)`` of the
        12 x 9 J at ``INVKIN(C)``. ``inf`` where two robots coincide; never raises there."""
        Ce = self._c_arg(C, "C")
        batch = Ce.shape[:-1]
        try:
            self._check_sides(Ce, "C")
            with np.errstate(all="ignore"):
                P = self._pinv(triangle_jacobian(self._solve(Ce, None)))
        except (SingularConfigurationError, ConvergenceError, ValueError):
            return math.inf if not batch else np.full(batch, np.inf)
        finite = np.isfinite(P).all(axis=(-2, -1))
        s = np.linalg.svd(np.where(finite[..., None, None], P, 1.0), compute_uv=False)
        with np.errstate(all="ignore"):
            cond = s[..., 0] / s[..., -1]
        cond = np.where(finite & np.isfinite(cond) & (cond < _SINGULAR_COND), cond, np.inf)
        return float(cond) if cond.ndim == 0 else cond

    def jacobian_condition(self, R: ArrayLike) -> NDArray[np.float64] | float:
        """``sigma_max / sigma_min`` of the 12 x 9 ``J(R)`` (unweighted), at robot poses."""
        Re = self._r_arg(R, "R")
        with np.errstate(all="ignore"):
            J = triangle_jacobian(Re)
        finite = np.isfinite(J).all(axis=(-2, -1))
        s = np.linalg.svd(np.where(finite[..., None, None], J, 1.0), compute_uv=False)
        with np.errstate(all="ignore"):
            cond = s[..., 0] / s[..., -1]
        cond = np.where(finite & np.isfinite(cond) & (cond < _SINGULAR_COND), cond, np.inf)
        return float(cond) if cond.ndim == 0 else cond

    def describe(self) -> str:
        """As :meth:`Cluster.describe`, with the redundancy spelled out."""
        extra = (f"\nredundant: {self.cluster_size} cluster variables for {self.size} DOF "
                 f"({self.cluster_size - self.size} consistency constraints); J is "
                 f"{self.cluster_size} x {self.size}, J^-1 the W-weighted pseudo-inverse "
                 f"(weights {dict(zip(self.cluster_vars, self.weights.tolist(), strict=True))})")
        return super().describe() + extra


def redundant_triangle(*, convention: str = "enu", **params: Any) -> RedundantTriangle:
    """Factory registered as ``triangle3_redundant`` (parameter: ``weights``)."""
    unknown = set(params) - {"weights"}
    if unknown:
        raise ValueError(f"triangle3_redundant: unknown parameters {sorted(unknown)}; "
                         "expected weights")
    return RedundantTriangle(params.get("weights"), convention=convention)
