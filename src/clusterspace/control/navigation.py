"""Adaptive navigation: the cluster as a moving sensor array that climbs, follows contours
of, or rides the ridge of a scalar field (paper Sec. X's task-level use of cluster space).

The robots sample a field (:class:`~clusterspace.models.fields.FieldSensor`); the samples of
the last ``window_s`` seconds, each at the estimated position of the robot that took it, are
fitted by least squares around the cluster's estimated centroid (:func:`fit_field`): a plane
(value and gradient) from 3 samples on, a quadric (and the Hessian) from 6 spread samples
on. The cluster's shape is what makes this work: a formation of three robots measures the
gradient at once, where a single robot would have to zig-zag.

:class:`FieldNavigator` is a desired motion (``motion(t) -> (C_des, dC_des)``) with an
``observe`` method the servo loop calls every tick with the new measurements. It holds the
shape and heading it starts from and moves the desired centroid:

- ``extremum``: up the gradient, ``v = gain g`` capped at ``speed`` (down it with
  ``direction = -1``), until the gradient vanishes at the peak;
- ``contour``: along the level set ``value = level`` at ``speed`` (higher values on the
  left for ``direction = +1``), plus a Newton correction ``gain (level - value) g / |g|^2``
  towards the level, capped at ``speed``;
- ``ridge``: along the direction of least curvature (the Hessian's eigenvector with the
  largest eigenvalue, from a quadric fit once the samples pin one down: the cluster must
  have moved; until then across the gradient) at ``speed``, keeping the direction of
  travel, plus ``gain`` times the gradient's component across it (which pulls the centroid
  back onto the crest).

The desired position never runs more than ``lead`` metres ahead of the estimated one (it
waits for the cluster), so a slow plant does not leave the estimate of the field behind.
Until a fit exists (too few samples, or all on one line) the motion holds still.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.models.sensors import FieldSample, batches_of

__all__ = ["FieldFit", "FieldNavigator", "fit_field"]

_MODES = ("extremum", "contour", "ridge")
#: A ridge's curvature is trusted from a quadric whose design is this well conditioned: a
#: cluster standing still samples three spots (plus the estimate's jitter), which does not.
_CURVATURE_CONDITION = 1e3


@dataclass(frozen=True)
class FieldFit:
    """A local least-squares model of a field around ``center``.

    Attributes
    ----------
    center : ndarray (2,)
        Where the model is expanded, m.
    value : float
        Fitted value at ``center``.
    gradient : ndarray (2,)
        Fitted gradient at ``center`` (units per m).
    hessian : ndarray (2, 2) or None
        Fitted Hessian (a quadric fit), None from a plane fit.
    samples : int
        Samples used.
    rms : float
        Root-mean-square residual of the fit.
    """

    center: NDArray[np.float64]
    value: float
    gradient: NDArray[np.float64]
    hessian: NDArray[np.float64] | None
    samples: int
    rms: float


def fit_field(P: ArrayLike, values: ArrayLike, center: ArrayLike | None = None, *,
              quadratic: bool | None = None, max_condition: float = 1e4) -> FieldFit | None:
    """Least-squares plane or quadric through field samples.

    Parameters
    ----------
    P : array_like, shape (k, 2)
        Sample positions, m.
    values : array_like, shape (k,)
        Sampled values; non-finite ones are dropped.
    center : array_like (2,), optional
        Expansion point (default: the samples' mean position).
    quadratic : bool, optional
        Fit a quadric (value, gradient and Hessian). Default: when at least 6 samples pin
        it down (the design's condition number under ``max_condition``); else a plane.
    max_condition : float
        Largest condition number of the design matrix (positions in units of the samples'
        spread) for which the samples count as pinning the model down.

    Returns
    -------
    FieldFit or None
        None when the samples do not determine the model (fewer than 3 for a plane, 6 for a
        quadric, or too close to a line, or to three spots for a quadric).

    Examples
    --------
    >>> import numpy as np
    >>> P = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    >>> f = fit_field(P, 1.0 + 0.5 * P[:, 0] - 0.25 * P[:, 1], center=[0.0, 0.0])
    >>> round(f.value, 6), f.gradient.round(6).tolist(), f.hessian
    (1.0, [0.5, -0.25], None)
    """
    A = np.asarray(P, dtype=float).reshape(-1, 2)
    v = np.asarray(values, dtype=float).reshape(-1)
    if len(v) != len(A):
        raise ValueError(f"values: expected {len(A)} values (one per position), got {len(v)}")
    ok = np.isfinite(v) & np.isfinite(A).all(axis=1)
    A, v = A[ok], v[ok]
    c = A.mean(axis=0) if center is None and len(A) else np.asarray(center, dtype=float)
    if len(v) < 3:
        return None
    d = A - c
    scale = max(float(np.abs(d).max()), 1e-9)  # conditioning: fit in units of the spread
    u = d / scale
    ones = np.ones(len(v))
    plane = np.column_stack([ones, u])
    quad = np.column_stack([plane, 0.5 * u[:, 0] ** 2, u[:, 0] * u[:, 1], 0.5 * u[:, 1] ** 2])
    quad_ok = None  # the quadric design's conditioning, checked at most once
    if quadratic is None:
        quad_ok = len(v) >= 6 and np.linalg.cond(quad) < max_condition
    use_quad = quad_ok if quadratic is None else quadratic
    X = quad if use_quad else plane
    if len(v) < X.shape[1]:
        return None
    if not (quad_ok if use_quad and quad_ok is not None else np.linalg.cond(X) < max_condition):
        return None
    coef, *_ = np.linalg.lstsq(X, v, rcond=None)
    rms = float(np.sqrt(np.mean((X @ coef - v) ** 2)))
    grad = coef[1:3] / scale
    hess = None
    if use_quad:
        hess = np.array([[coef[3], coef[4]], [coef[4], coef[5]]]) / scale**2
    return FieldFit(c, float(coef[0]), grad, hess, len(v), rms)


def _cap(v: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    n = float(np.hypot(v[0], v[1]))
    return v * (limit / n) if n > limit else v


class FieldNavigator:
    """A desired motion that moves the cluster through a field by what its robots sample.

    Parameters
    ----------
    cluster : Cluster
        A planar cluster with position variables ``xc``, ``yc``.
    C0 : array_like (N,)
        Initial desired cluster vector: its shape, relative orientations and heading are
        held; its position ``(xc, yc)`` moves.
    mode : {"extremum", "contour", "ridge"}
    speed : float
        Largest speed of the desired centroid, m/s.
    gain : float
        ``extremum``: m/s per unit of gradient; ``contour``: fraction of the level error
        corrected per second; ``ridge``: m/s per unit of cross-ridge gradient.
    level : float, optional
        The contour's value (``contour`` only; required there).
    direction : {1, -1}
        ``extremum``: +1 climbs, -1 descends. ``contour``: +1 keeps higher values on the
        left. ``ridge``: +1 sets off along ``initial_heading``, -1 against it.
    window_s : float
        Samples older than this are forgotten, s.
    lead : float
        Largest distance of the desired centroid ahead of the estimated one, m.
    initial_heading : float
        ``ridge``: the direction (rad, ENU) the ridge is first followed in.

    Examples
    --------
    >>> import numpy as np
    >>> from clusterspace.kinematics import cluster
    >>> tri = cluster("triangle3")
    >>> C0 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 4.0, 4.0, np.pi / 3])
    >>> nav = FieldNavigator(tri, C0, mode="extremum", speed=0.5, gain=1.0)
    >>> C, dC = nav(0.0)
    >>> dC.tolist() == [0.0] * 9   # no samples yet: hold
    True
    """

    def __init__(self, cluster: Any, C0: ArrayLike, *, mode: str = "extremum",
                 speed: float = 0.5, gain: float = 1.0, level: float | None = None,
                 direction: int = 1, window_s: float = 5.0, lead: float = 2.0,
                 initial_heading: float = 0.0) -> None:
        if mode not in _MODES:
            raise ValueError(f"mode: expected one of {list(_MODES)}, got {mode!r}")
        if mode == "contour" and (level is None or not math.isfinite(level)):
            raise ValueError("level: the contour mode needs the contour's value (a number)")
        for name, value in (("speed", speed), ("gain", gain), ("window_s", window_s),
                            ("lead", lead)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        if direction not in (1, -1):
            raise ValueError(f"direction: expected 1 or -1, got {direction!r}")
        names = tuple(getattr(cluster, "cluster_vars", ()))
        if "xc" not in names or "yc" not in names:
            raise ValueError(f"cluster: expected a planar cluster with xc and yc, got {names}")
        self.C = np.array(C0, dtype=float).reshape(-1)
        if self.C.shape != (cluster.size,) or not np.isfinite(self.C).all():
            raise ValueError(f"C0: expected {cluster.size} finite values, got shape "
                             f"{np.shape(C0)}")
        self.cluster = cluster
        self.ix, self.iy = cluster.index("xc"), cluster.index("yc")
        self.n, self.width = int(cluster.n), int(cluster.m)
        self.mode, self.speed, self.gain = mode, float(speed), float(gain)
        self.level = None if level is None else float(level)
        self.direction, self.window_s, self.lead = int(direction), float(window_s), float(lead)
        self._travel = np.array([math.cos(initial_heading), math.sin(initial_heading)]) \
            * self.direction
        self._samples: deque[tuple[float, NDArray, NDArray]] = deque()
        self._centroid: NDArray[np.float64] | None = None  # of the robots: the fit's centre
        self._position: NDArray[np.float64] | None = None  # estimated (xc, yc)
        self._velocity = np.zeros(2)
        self._t: float | None = None
        self.fit: FieldFit | None = None
        """The last fit of the field (None until there are enough samples)."""

    # ------------------------------------------------------------------ loop input
    def observe(self, t: float, measurements: Iterable[Any], R_hat: ArrayLike | None) -> None:
        """Take this tick's measurements and estimated robot vector (None: no estimate)."""
        if R_hat is None:
            self._velocity = np.zeros(2)
            return
        R = np.asarray(R_hat, dtype=float).reshape(self.n, self.width)
        P = R[:, :2]
        for b in batches_of(measurements, (FieldSample,)):
            # each sample at its robot's estimated position now (latency is small at the
            # speeds a sampling cluster moves at)
            self._samples.append((b.t, P[b.robot].copy(), b.values[:, 0].copy()))
        while self._samples and self._samples[0][0] < t - self.window_s:
            self._samples.popleft()
        self._centroid = P.mean(axis=0)
        try:
            C_hat = self.cluster.forward(R.reshape(-1))
            self._position = np.array([C_hat[self.ix], C_hat[self.iy]])
        except ValueError:  # a singular estimate: no position to wait for this tick
            self._position = None
        if not self._samples:
            self.fit = None
        else:
            pos = np.concatenate([s[1] for s in self._samples])
            val = np.concatenate([s[2] for s in self._samples])
            # A plane gives the gradient with the least noise; only the ridge needs the
            # curvature, from a quadric where the samples pin one down.
            self.fit = fit_field(pos, val, self._centroid, quadratic=False)
            if self.mode == "ridge" and self.fit is not None:
                quad = fit_field(pos, val, self._centroid, quadratic=None,
                                 max_condition=_CURVATURE_CONDITION)
                if quad is not None and quad.hessian is not None:
                    self.fit = FieldFit(self.fit.center, self.fit.value, self.fit.gradient,
                                        quad.hessian, self.fit.samples, self.fit.rms)
        self._velocity = self._law(self.fit)

    def _law(self, fit: FieldFit | None) -> NDArray[np.float64]:
        if fit is None:
            return np.zeros(2)
        g = fit.gradient
        gn = float(np.hypot(*g))
        if self.mode == "extremum":
            return _cap(self.direction * self.gain * g, self.speed)
        if gn < 1e-12:
            return np.zeros(2)
        if self.mode == "contour":
            tangent = self.direction * np.array([-g[1], g[0]]) / gn  # higher values on the left
            correction = self.gain * (self.level - fit.value) * g / (gn * gn)
            return _cap(self.speed * tangent + _cap(correction, self.speed), self.speed)
        # ridge: the direction of least curvature from the Hessian; until there is one, across
        # the gradient (which, beside the crest, points at it)
        if fit.hessian is not None:
            _w, V = np.linalg.eigh(fit.hessian)
            along = V[:, 1]
        else:
            along = np.array([-g[1], g[0]]) / gn
        if float(along @ self._travel) < 0:
            along = -along
        self._travel = along
        across = g - (g @ along) * along
        return _cap(self.speed * along + self.gain * across, self.speed)

    # ------------------------------------------------------------------ motion
    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The desired cluster vector and its rate at ``t`` (integrating the centroid)."""
        if self._t is not None and t > self._t:
            step = self._velocity * (t - self._t)
            self.C[self.ix] += step[0]
            self.C[self.iy] += step[1]
        self._t = t
        v = self._velocity
        if self._position is not None:
            ahead = np.array([self.C[self.ix], self.C[self.iy]]) - self._position
            dist = float(np.hypot(*ahead))
            if dist > self.lead:
                # wait for the cluster: pull the desired position back onto the lead circle
                back = ahead * (self.lead / dist)
                self.C[self.ix] = self._position[0] + back[0]
                self.C[self.iy] = self._position[1] + back[1]
                if float(v @ ahead) > 0:
                    v = np.zeros(2)
        dC = np.zeros_like(self.C)
        dC[self.ix], dC[self.iy] = v
        return self.C.copy(), dC
