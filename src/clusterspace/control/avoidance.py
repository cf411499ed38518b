"""Obstacle and collision avoidance in cluster space (paper refs. [36]-[38]).

Obstacles are circles and polygons in the world frame (ENU, m). Three pieces:

* :class:`RepulsiveField`: potential-field repulsion on every robot-obstacle and robot-robot
  distance, as a robot-space velocity ``v_rep`` (N,). The classic FIRAS field: for a
  clearance ``h`` inside the influence distance ``rho``, the push is
  ``gain (1/h - 1/rho) / h^2`` along the outward normal, capped at ``max_push``.
* :meth:`RepulsiveField.cluster_term`: maps ``v_rep`` into the cluster-space command ``u``
  (a ``cluster_term`` for :class:`~clusterspace.control.ClusterController`), so the cluster
  *keeps its shape where it can and deforms where it must*. With ``A = J^-1`` the robot-space
  motion of each cluster variable, the term solves

      u_rep = argmin_u  |A u - v_rep|^2 + mu u_S^T u_S,   mu = mu_0 c^2

  where ``u_S`` are the shape components and ``c`` in [0, 1] is how much room is left before
  the tightest constraint (``c = (h - h_min) / (rho - h_min)`` at the closest robot). Far from
  trouble (``c`` near 1) the shape is expensive and the cluster moves rigidly (position and
  orientation); as the closest clearance shrinks toward its minimum the shape penalty
  vanishes and ``u_rep`` becomes ``J v_rep``: the cluster deforms as much as the robots need.
* :class:`SafetyFilter`: the hard part of "a minimum inter-robot distance that holds". After
  the controller and its limits, the robot velocities are corrected (a few Gauss-Seidel passes
  over the active constraints, a discrete control-barrier condition) so that every pair
  distance ``d`` obeys ``d/dt d >= -gamma (d - d_min - buffer)`` and every obstacle clearance
  ``h`` obeys ``d/dt h >= -gamma (h - margin - buffer)``. Robots then approach a constraint at
  most exponentially and stop short of it; ``buffer`` (default 0.1 m) absorbs the plant's lag
  and the estimate's noise (keep ``gamma`` well below ``1 / lag``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import ROBOT_RADIUS
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "Circle",
    "Obstacle",
    "Polygon",
    "RepulsiveField",
    "SafetyFilter",
    "clearances",
    "obstacle_from_dict",
]


@dataclass(frozen=True)
class Circle:
    """A circular obstacle: centre ``(x, y)`` and ``radius`` (m)."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"circle radius: expected a positive number, got {self.radius!r}")

    def signed_distance(self, P: NDArray) -> tuple[NDArray, NDArray]:
        """Signed distance of points ``P`` (k, 2) to the boundary (negative inside) and the
        outward unit normals (k, 2)."""
        d = P - np.asarray(self.center, dtype=float)
        r = np.hypot(d[:, 0], d[:, 1])
        safe = np.where(r > 1e-12, r, 1.0)
        n = np.where((r > 1e-12)[:, None], d / safe[:, None], np.array([1.0, 0.0]))
        return r - self.radius, n


@dataclass(frozen=True)
class Polygon:
    """A simple polygon obstacle (vertices in order, either orientation, m)."""

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        V = np.asarray(self.vertices, dtype=float)
        if V.ndim != 2 or V.shape[1] != 2 or len(V) < 3 or not np.isfinite(V).all():
            raise ValueError("polygon vertices: expected at least 3 finite (x, y) points")

    def signed_distance(self, P: NDArray) -> tuple[NDArray, NDArray]:
        """Signed distance (negative inside) and outward unit normals, as :class:`Circle`."""
        V = np.asarray(self.vertices, dtype=float)
        A, B = V, np.roll(V, -1, axis=0)
        AB = B - A  # (e, 2)
        AP = P[:, None, :] - A[None, :, :]  # (k, e, 2)
        t = np.clip((AP * AB).sum(-1) / (AB * AB).sum(-1), 0.0, 1.0)
        Q = A[None] + t[..., None] * AB[None]
        D = P[:, None, :] - Q
        dist = np.hypot(D[..., 0], D[..., 1])
        k = np.argmin(dist, axis=1)
        idx = np.arange(len(P))
        dmin = dist[idx, k]
        vec = D[idx, k]
        # even-odd rule for inside
        xi, yi = A[:, 0], A[:, 1]
        xj, yj = B[:, 0], B[:, 1]
        px, py = P[:, 0:1], P[:, 1:2]
        cond = (yi > py) != (yj > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = (xj - xi) * (py - yi) / (yj - yi) + xi
        inside = (cond & (px < xint)).sum(axis=1) % 2 == 1
        safe = np.where(dmin > 1e-12, dmin, 1.0)
        n = vec / safe[:, None]
        n = np.where(inside[:, None], -n, n)
        return np.where(inside, -dmin, dmin), n


Obstacle = Circle | Polygon


def obstacle_from_dict(spec: dict) -> Obstacle:
    """An obstacle from ``{"circle": {"center": [x, y], "radius": r}}``-like data.

    Accepted forms: ``{"type": "circle", "center": [x, y], "radius": r}`` and
    ``{"type": "polygon", "vertices": [[x, y], ...]}``.
    """
    kind = spec.get("type")
    if kind == "circle":
        c = spec.get("center")
        return Circle((float(c[0]), float(c[1])), float(spec.get("radius", 0.0)))
    if kind == "polygon":
        return Polygon(tuple((float(x), float(y)) for x, y in spec.get("vertices", ())))
    raise ValueError(f"obstacle type: expected 'circle' or 'polygon', got {kind!r}")


def _positions(R: ArrayLike, m: int = 3) -> NDArray:
    R = np.asarray(R, dtype=float)
    return R.reshape(-1, m)[:, :2]


def clearances(R: ArrayLike, obstacles: Sequence[Obstacle], robot_radius: float = 0.0,
               m: int = 3) -> tuple[float, float]:
    """``(smallest robot-robot distance, smallest robot-obstacle clearance)`` at poses ``R``.

    The clearance is the signed distance from a robot's centre to the obstacle boundary minus
    ``robot_radius``: negative means the robot overlaps (or is inside) an obstacle.
    """
    P = _positions(R, m)
    diff = P[:, None, :] - P[None, :, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    d[np.diag_indices(len(P))] = np.inf
    h = math.inf
    for ob in obstacles:
        sd, _ = ob.signed_distance(P)
        h = min(h, float(sd.min()) - robot_radius)
    return float(d.min()), h


@dataclass
class RepulsiveField:
    """Repulsion from obstacles and between robots, in robot space and mapped to cluster space.

    Parameters
    ----------
    obstacles : sequence of Circle or Polygon
    robot_radius : float
        Robot footprint radius, m (clearances are measured from the footprint).
    influence : float
        ``rho``: obstacle clearance below which the field acts, m.
    gain : float
        Field gain (m^3/s).
    min_distance : float
        Minimum robot-robot centre distance, m.
    pair_influence : float
        Robot-robot distance below which robots repel, m (> ``min_distance``).
    max_push : float
        Cap on any one repulsive velocity, m/s.
    shape_penalty : float
        ``mu_0``: how expensive shape deformation is while there is room (see module doc).
    """

    obstacles: Sequence[Obstacle] = field(default_factory=tuple)
    robot_radius: float = ROBOT_RADIUS
    influence: float = 1.0
    gain: float = 0.02
    min_distance: float = 1.0
    pair_influence: float = 2.0
    max_push: float = 1.0
    shape_penalty: float = 20.0
    margin: float = 0.05

    def __post_init__(self) -> None:
        if not self.pair_influence > self.min_distance:
            raise ValueError("pair_influence: expected a distance larger than min_distance")
        if not (self.influence > self.margin >= 0):
            raise ValueError("influence: expected a distance larger than margin (>= 0)")

    def _firas(self, h: NDArray, h_min: float, rho: float) -> NDArray:
        # FIRAS on the room left above the hard minimum, zero outside the influence distance
        x = np.maximum(h - h_min, 1e-3)
        span = rho - h_min
        mag = np.where(x < span, self.gain * (1.0 / x - 1.0 / span) / (x * x), 0.0)
        return np.minimum(mag, self.max_push)

    def robot_velocity(self, R: ArrayLike, m: int = 3) -> tuple[NDArray, float]:
        """Repulsive robot velocity (N,) and the room factor ``c`` in [0, 1] (0: at a limit)."""
        P = _positions(R, m)
        k = len(P)
        v = np.zeros((k, 2))
        room = 1.0
        for ob in self.obstacles:
            sd, n = ob.signed_distance(P)
            h = sd - self.robot_radius
            v += self._firas(h, self.margin, self.influence)[:, None] * n
            room = min(room, float(np.clip((h.min() - self.margin)
                                           / (self.influence - self.margin), 0.0, 1.0)))
        if k > 1:
            diff = P[:, None, :] - P[None, :, :]
            d = np.hypot(diff[..., 0], diff[..., 1])
            np.fill_diagonal(d, np.inf)
            n = diff / np.where(np.isfinite(d), np.maximum(d, 1e-9), 1.0)[..., None]
            mag = self._firas(d, self.min_distance, self.pair_influence)
            np.fill_diagonal(mag, 0.0)
            v += (mag[..., None] * n).sum(axis=1)
            room = min(room, float(np.clip((d.min() - self.min_distance)
                                           / (self.pair_influence - self.min_distance), 0, 1)))
        out = np.zeros((k, m))
        out[:, :2] = v
        return out.reshape(-1), room

    def cluster_term(self, cluster: Cluster):
        """Cluster-space extra term: ``v_rep`` mapped into ``u`` with the shape-keeping weight.

        See the module docstring for the weighted least-squares map. Use it in
        ``ClusterController(..., extra_terms=[field.cluster_term(cluster)])``.
        """
        shape = np.array([k == "shape" for k in cluster.kinds])
        mu0 = float(self.shape_penalty)

        def avoidance(ctx) -> NDArray:
            R = ctx.R_hat
            v, room = self.robot_velocity(R, cluster.m)
            if not v.any():
                return np.zeros(cluster.size)
            try:
                A = cluster.inverse_jacobian(ctx.C_hat)
            except ValueError:
                return np.zeros(cluster.size)
            mu = mu0 * room * room
            H = A.T @ A + np.diag(np.where(shape, mu, 0.0))
            # the minimum-norm regulariser keeps H invertible near singular shapes
            H += 1e-9 * np.eye(cluster.size)
            return np.linalg.solve(H, A.T @ v)

        avoidance.space = "cluster"  # type: ignore[attr-defined]
        return avoidance


@dataclass
class SafetyFilter:
    """Minimum robot-robot distance and obstacle clearance that hold (see module doc).

    Parameters
    ----------
    obstacles : sequence of Circle or Polygon
    min_distance : float
        Robot-robot centre distance never to go below, m.
    robot_radius : float
        Footprint radius, m.
    margin : float
        Clearance to keep between footprint and obstacle, m.
    gamma : float
        Barrier rate, 1/s.
    buffer : float
        Extra distance the barrier keeps on top of ``min_distance`` and ``margin``, m, so the
        minimum holds in spite of the plant's lag and the estimate's noise (the filter acts
        on estimated poses).
    passes : int
        Gauss-Seidel passes over the constraints.
    """

    obstacles: Sequence[Obstacle] = field(default_factory=tuple)
    min_distance: float = 1.0
    robot_radius: float = ROBOT_RADIUS
    margin: float = 0.05
    gamma: float = 1.0
    buffer: float = 0.1
    passes: int = 4
    active: int = 0  # constraints corrected at the last call (for logs)

    def apply(self, R: ArrayLike, dR: ArrayLike, m: int = 3) -> NDArray:
        """Corrected robot velocities (N,), world frame."""
        P = _positions(R, m)
        V = np.array(dR, dtype=float).reshape(-1, m)
        k = len(P)
        g = self.gamma
        obs = []
        for ob in self.obstacles:
            sd, n = ob.signed_distance(P)
            obs.append((sd - self.robot_radius - self.margin - self.buffer, n))
        count = 0
        for _ in range(self.passes):
            changed = False
            for i in range(k):
                for j in range(i + 1, k):
                    dv = P[i] - P[j]
                    d = math.hypot(dv[0], dv[1])
                    if d < 1e-9:
                        continue
                    n = dv / d
                    rate = float(n @ (V[i, :2] - V[j, :2]))
                    need = -g * (d - self.min_distance - self.buffer)
                    if rate < need - 1e-12:
                        delta = need - rate
                        V[i, :2] += 0.5 * delta * n
                        V[j, :2] -= 0.5 * delta * n
                        changed = True
                        count += 1
            for h, n in obs:
                for i in range(k):
                    rate = float(n[i] @ V[i, :2])
                    need = -g * h[i]
                    if rate < need - 1e-12:
                        V[i, :2] += (need - rate) * n[i]
                        changed = True
                        count += 1
            if not changed:
                break
        self.active = count
        return V.reshape(-1)
