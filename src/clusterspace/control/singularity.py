"""Singularities (paper Sec. VIII-A/B): a robust inverse, shape limits, equivalent geometry.

Three tools, each usable on its own:

* :class:`DampedLeastSquares`, the ``inverse="dls"`` strategy of
  :class:`~clusterspace.control.ClusterController`. With the singular value decomposition
  ``J^-1 = U diag(s_i) V^T`` (so ``J`` has singular values ``sigma_i = 1 / s_i``), the command is
  ``dR = U diag(g_i) V^T u`` with ``g_i = s_i / (1 + lambda^2 s_i^2)``, which is the damped least
  squares solution ``dR = J^T (J J^T + lambda^2 I)^-1 u`` written through J^-1.
  **Damping schedule** (Nakamura & Hanafusa 1986; Chiaverini 1997): with
  ``sigma_min = 1 / s_max`` the smallest singular value of ``J``,

      lambda^2 = 0                                           if sigma_min >= eps
      lambda^2 = lambda_max^2 (1 - (sigma_min / eps)^2)      if sigma_min <  eps

  so the inverse is exact away from singularities, the damping grows smoothly (C^1 in
  ``sigma_min^2``) as the cluster nears one, and the gain in any direction is bounded by
  ``1 / (2 lambda_max)`` at the singularity itself. Defaults: ``eps = 0.03`` (for
  ``triangle3`` with p = q = 10 m that is beta of about 176 deg; at beta = 90 deg
  sigma_min = 0.085) and ``lambda_max = 0.05`` (gain at most 10 m per unit command). The
  units are mixed (m and rad), as in the condition number the paper's Sec. VIII-B monitors.
* :class:`ShapePolicy`: limits on shape variables (the desired motion is clamped into them
  and an optional barrier term pushes the estimate back inside) and default values for shape
  variables of little interest (Sec. VIII-A: "the skew angle of a triangular formation").
* :func:`equivalent_line_geometry` (a
  :class:`~clusterspace.kinematics.cluster.RelabelledCluster`; by name
  ``cs.cluster("triangle3[213]")``): the paper's "equivalent geometry" for the 3-robot
  straight line. The line with robot 1 in the middle is singular in ``triangle3``
  (p = q, beta = pi); with the robots relabelled so that an end robot is robot 1 the same line
  is ``beta = 0, q = 2 p``, far from any singularity. Switching to the relabelled template
  while running is a template switch
  (:class:`~clusterspace.control.templates.TemplateSwitcher`), bumpless.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import SingularConfigurationError, wrap_angle
from clusterspace.kinematics.cluster import Cluster, RelabelledCluster

__all__ = [
    "DampedLeastSquares",
    "DampingSchedule",
    "RelabelledCluster",
    "ShapePolicy",
    "equivalent_line_geometry",
    "triangle3_policy",
]


# ----------------------------------------------------------------------------- DLS
@dataclass(frozen=True)
class DampingSchedule:
    """Damping ``lambda`` as a function of the smallest singular value of ``J``.

    Parameters
    ----------
    threshold : float
        ``eps``: no damping while ``sigma_min(J) >= eps``.
    max_damping : float
        ``lambda_max``: damping at ``sigma_min = 0``.

    Examples
    --------
    >>> s = DampingSchedule(threshold=0.03, max_damping=0.05)
    >>> s.damping(0.1), round(s.damping(0.0), 3), 0 < s.damping(0.02) < 0.05
    (0.0, 0.05, True)
    """

    threshold: float = 0.03
    max_damping: float = 0.05

    def __post_init__(self) -> None:
        for what in ("threshold", "max_damping"):
            v = getattr(self, what)
            if not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ValueError(f"damping schedule {what}: expected a positive number, got {v!r}")

    def damping(self, sigma_min: float) -> float:
        """``lambda`` for the given smallest singular value of ``J``."""
        if sigma_min >= self.threshold:
            return 0.0
        ratio = max(sigma_min, 0.0) / self.threshold
        return self.max_damping * math.sqrt(1.0 - ratio * ratio)


class DampedLeastSquares:
    """Singularity-robust inverse: damped least squares through ``J^-1`` (``inverse="dls"``).

    ``evaluate(cluster, C)`` returns ``M = U diag(s_i / (1 + lambda^2 s_i^2)) V^T`` and the
    *undamped* condition number of ``J^-1`` (the monitor keeps showing how close the cluster is
    to a singularity). The strategy bounds its own gains (``bounded = True``: no direction is
    amplified by more than ``1 / (2 lambda)``), so the controller's condition guard, which
    fades the whole command out, does not act on top of it. ``lambda`` of the last evaluation
    is :attr:`last_damping`.

    Parameters
    ----------
    schedule : DampingSchedule, optional

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3")
    >>> dls = DampedLeastSquares()
    >>> C = np.array([0, 0, 0, 0, 0, 0, 10, 10, np.radians(179.9)])
    >>> M, kappa = dls.evaluate(cl, C)
    >>> bool(kappa > 1e5), bool(np.linalg.norm(M, 2) <= 1 / (2 * dls.last_damping))
    (True, True)
    """

    name = "dls"
    bounded = True

    def __init__(self, schedule: DampingSchedule | None = None) -> None:
        self.schedule = schedule if schedule is not None else DampingSchedule()
        self.last_damping = 0.0

    def evaluate(self, cluster: Cluster, C: NDArray[np.float64]
                 ) -> tuple[NDArray[np.float64] | None, float]:
        try:
            Ji = cluster.inverse_jacobian(C)
        except SingularConfigurationError:
            # Exactly singular (J^-1 undefined): no usable matrix; the controller commands zero
            # for this tick. It has probability zero with real sensing.
            self.last_damping = self.schedule.max_damping
            return None, math.inf
        U, s, Vt = np.linalg.svd(Ji)
        kappa = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
        lam = self.schedule.damping(1.0 / s[0])
        self.last_damping = lam
        if lam == 0.0:
            return Ji, kappa
        g = s / (1.0 + lam * lam * s * s)
        return (U * g) @ Vt, kappa


def _register() -> None:
    # Make inverse="dls" available wherever the controller is (no-op without it).
    try:
        from clusterspace.control.controller import register_inverse
    except ImportError:  # pragma: no cover - the control core is always there once merged
        return
    register_inverse("dls", DampedLeastSquares)


_register()


# ----------------------------------------------------------------------------- shape policy
@dataclass(frozen=True)
class ShapePolicy:
    """Keep a cluster away from singular shapes; supply defaults for uninteresting ones.

    Parameters
    ----------
    limits : mapping of str to (lo, hi)
        Allowed interval of shape (or any) cluster variables, SI units (angles in rad,
        ``lo < hi`` inside (-pi, pi]). The desired motion is clamped into them.
    defaults : mapping of str to float
        Values used for variables an operator does not give (:meth:`complete`).
    barrier_gain : float
        Gain (1/s) of the barrier term (:meth:`barrier_term`) that pushes the *estimated*
        shape back inside a limit it has crossed by more than ``margin``.
    margin : mapping of str to float
        Dead band per variable for the barrier (default 0).

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3")
    >>> pol = triangle3_policy(min_side=1.0)
    >>> C = np.array([0, 0, 0, 0, 0, 0, 10, 10, np.radians(179)])
    >>> Cd, dCd, active = pol.apply(cl, C, np.ones(9))
    >>> round(float(np.degrees(Cd[8])), 1), float(dCd[8]), active
    (165.0, 0.0, True)
    """

    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    defaults: Mapping[str, float] = field(default_factory=dict)
    barrier_gain: float = 0.5
    margin: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, lim in self.limits.items():
            try:
                lo, hi = (float(v) for v in lim)
            except (TypeError, ValueError):
                raise ValueError(f"limits[{name!r}]: expected (lo, hi), got {lim!r}") from None
            if not lo < hi:
                raise ValueError(f"limits[{name!r}]: expected lo < hi, got ({lo}, {hi})")

    def _arrays(self, cluster: Cluster) -> tuple[NDArray, NDArray, NDArray]:
        lo = np.full(cluster.size, -np.inf)
        hi = np.full(cluster.size, np.inf)
        mg = np.zeros(cluster.size)
        for name, (a, b) in self.limits.items():
            j = cluster.index(name)
            lo[j], hi[j] = a, b
        for name, v in self.margin.items():
            mg[cluster.index(name)] = float(v)
        return lo, hi, mg

    def apply(self, cluster: Cluster, C_des: ArrayLike, dC_des: ArrayLike | None = None
              ) -> tuple[NDArray, NDArray, bool]:
        """Clamp a desired pose into the limits; zero the desired rate where clamped.

        Angle variables are compared after wrapping; an angle outside ``(lo, hi)`` goes to the
        nearer end of the interval on the circle.

        Returns
        -------
        C_des, dC_des : ndarray
        active : bool
            A limit changed the desired motion.
        """
        C = np.array(C_des, dtype=float)
        dC = np.zeros_like(C) if dC_des is None else np.array(dC_des, dtype=float)
        lo, hi, _ = self._arrays(cluster)
        ang = cluster.angle_mask
        active = False
        for j in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)):
            v = C[j]
            if ang[j]:
                v = float(wrap_angle(v))
                if lo[j] <= v <= hi[j]:
                    continue
                # nearer end on the circle
                d_lo = abs(float(wrap_angle(v - lo[j])))
                d_hi = abs(float(wrap_angle(v - hi[j])))
                if abs(d_lo - d_hi) < 1e-9:
                    # equidistant (e.g. beta = pi with symmetric limits): keep the sign, so
                    # a cluster at +160 deg is not sent the long way round through the line
                    C[j] = hi[j] if v > 0 else lo[j]
                else:
                    C[j] = lo[j] if d_lo < d_hi else hi[j]
            else:
                if lo[j] <= v <= hi[j]:
                    continue
                C[j] = min(max(v, lo[j]), hi[j])
            dC[j] = 0.0
            active = True
        return C, dC, active

    def complete(self, cluster: Cluster, given: Mapping[str, float],
                 base: ArrayLike | None = None) -> NDArray:
        """A full desired cluster vector from the variables an operator gives.

        Unnamed variables take the policy's default, else the value in ``base`` (for example
        the current estimate), else 0. The result is clamped into the limits.
        """
        C = np.zeros(cluster.size) if base is None else np.array(base, dtype=float)
        for name, v in self.defaults.items():
            C[cluster.index(name)] = float(v)
        for name, v in given.items():
            C[cluster.index(name)] = float(v)
        return self.apply(cluster, C)[0]

    def limit_motion(self, cluster: Cluster, motion):
        """Wrap a desired motion ``motion(t) -> (C_des, dC_des)`` so it respects the limits."""

        def limited(t: float):
            C, dC = motion(t)
            C2, dC2, _ = self.apply(cluster, C, dC)
            return C2, dC2

        limited.__doc__ = f"{getattr(motion, '__doc__', '')} (shape-limited)"
        return limited

    def barrier_term(self, cluster: Cluster):
        """A cluster-space extra term: ``-k (C_hat - limit)`` on variables past a limit.

        Pass it in ``extra_terms=``; it does nothing while the estimate is inside the limits
        (plus margin), so it never fights the law in normal operation.
        """
        lo, hi, mg = self._arrays(cluster)
        ang = cluster.angle_mask
        k = float(self.barrier_gain)

        def barrier(ctx) -> NDArray:
            C = np.asarray(ctx.C_hat, dtype=float)
            out = np.zeros(cluster.size)
            for j in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)):
                v = C[j]
                if ang[j]:
                    below = float(wrap_angle(v - lo[j]))
                    above = float(wrap_angle(v - hi[j]))
                    if lo[j] <= v <= hi[j]:
                        continue
                    over = above if abs(above) < abs(below) else below
                else:
                    over = v - hi[j] if v > hi[j] else (v - lo[j] if v < lo[j] else 0.0)
                if abs(over) > mg[j]:
                    out[j] = -k * (over - math.copysign(mg[j], over))
            return out

        barrier.space = "cluster"  # type: ignore[attr-defined]
        return barrier


def triangle3_policy(min_side: float = 1.0, max_side: float = 50.0,
                     max_beta_deg: float = 165.0, min_beta_deg: float | None = None
                     ) -> ShapePolicy:
    """The default shape policy for ``triangle3``.

    p, q in ``[min_side, max_side]`` (``p = 0`` / ``q = 0`` are singular and collisions);
    ``|beta| <= max_beta_deg`` keeps away from the line with robot 1 in the middle. With
    ``min_beta_deg`` the triangle also keeps its chirality (``beta >= min_beta_deg``).
    """
    lo_b = -math.radians(max_beta_deg) if min_beta_deg is None else math.radians(min_beta_deg)
    return ShapePolicy(
        limits={"p": (min_side, max_side), "q": (min_side, max_side),
                "beta": (lo_b, math.radians(max_beta_deg))},
    )


# ----------------------------------------------------------------------------- relabelling
def equivalent_line_geometry(base: Cluster, middle: int = 1) -> RelabelledCluster:
    """``triangle3`` relabelled so that a straight line with robot ``middle`` in the middle is
    regular (paper Sec. VIII-B, "equivalent geometries").

    The line (real) robot ``middle`` between the other two is ``p = q, beta = pi`` in
    ``triangle3``: singular. In the returned template an end robot plays robot 1 and the middle
    robot plays robot 2, so the same line is ``beta = 0, q = 2 p``.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> tri = cs.cluster("triangle3")
    >>> R = np.array([0, 0, 0, 5, 0, 0, -5, 0, 0.0])   # robot 1 in the middle of a line
    >>> bool(tri.condition(tri.forward(R + [0, 0.01, 0, 0, 0, 0, 0, 0, 0])) > 1e3)
    True
    >>> eq = equivalent_line_geometry(tri)
    >>> C = eq.forward(R); round(float(C[8]), 6), round(float(C[7] / C[6]), 6)
    (0.0, 2.0)
    >>> bool(eq.condition(C) < 100)
    True
    """
    if base.n != 3:
        raise ValueError(f"equivalent_line_geometry: expected a 3-robot cluster, got {base.n}")
    if middle not in (1, 2, 3):
        raise ValueError(f"middle: expected robot 1, 2 or 3, got {middle!r}")
    ends = [i for i in (1, 2, 3) if i != middle]
    return RelabelledCluster(base, (ends[0], middle, ends[1]))
