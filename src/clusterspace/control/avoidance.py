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
from typing import Any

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
    "neighbour_pairs",
    "obstacle_from_dict",
    "safety_passes",
    "shape_keeping_command",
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


# ------------------------------------------------------------------ neighbours of a swarm
# Above this many robots the pair terms take only the pairs a spatial index (scipy's cKDTree)
# finds within a radius that covers every pair that can act; below it, and without scipy,
# the plain all-pairs loops run (they are the reference the tests compare against).
NEIGHBOUR_MIN_ROBOTS = 16


def _tree(P: NDArray) -> Any:
    """A cKDTree of the positions ``P`` (k, 2), or None without scipy or for NaN or inf."""
    if not np.isfinite(P).all():
        return None
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # scipy lives in the ``sim`` extra
        return None
    return cKDTree(P)


def neighbour_pairs(P: ArrayLike, radius: float, tree: Any = None) -> NDArray[np.intp]:
    """Pairs ``(i, j)``, ``i < j``, of positions ``P`` (k, 2) at most ``radius`` apart, as a
    (p, 2) array in the all-pairs loop's order (by ``i``, then ``j``).

    Needs scipy (``cKDTree.query_pairs``): O(k log k + p) instead of the k^2 / 2 pairs.
    """
    P = np.asarray(P, dtype=float)
    if tree is None:
        tree = _tree(P)
        if tree is None:
            raise ValueError("P: expected finite positions (and scipy installed)")
    pairs = tree.query_pairs(float(radius), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.intp)
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.ascontiguousarray(pairs[order], dtype=np.intp)


def clearances(R: ArrayLike, obstacles: Sequence[Obstacle], robot_radius: float = 0.0,
               m: int = 3) -> tuple[float, float]:
    """``(smallest robot-robot distance, smallest robot-obstacle clearance)`` at poses ``R``.

    The clearance is the signed distance from a robot's centre to the obstacle boundary minus
    ``robot_radius``: negative means the robot overlaps (or is inside) an obstacle.
    """
    P = _positions(R, m)
    tree = _tree(P) if len(P) > NEIGHBOUR_MIN_ROBOTS else None
    if tree is not None:
        # the nearest other robot of each robot, from the spatial index (O(n log n))
        dist, _ = tree.query(P, k=2)
        dmin = float(dist[:, 1].min())
    else:
        diff = P[:, None, :] - P[None, :, :]
        d = np.hypot(diff[..., 0], diff[..., 1])
        d[np.diag_indices(len(P))] = np.inf
        dmin = float(d.min())
    h = math.inf
    for ob in obstacles:
        sd, _ = ob.signed_distance(P)
        h = min(h, float(sd.min()) - robot_radius)
    return dmin, h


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

    def robot_velocity(self, R: ArrayLike, m: int = 3,
                       method: str = "auto") -> tuple[NDArray, float]:
        """Repulsive robot velocity (N,) and the room factor ``c`` in [0, 1] (0: at a limit).

        ``method`` as :class:`SafetyFilter`'s: ``"all-pairs"`` (the reference, k x k
        arrays), ``"neighbours"`` (only the pairs closer than ``pair_influence``, beyond
        which the field is zero, from a spatial index), ``"auto"`` (neighbours above
        ``NEIGHBOUR_MIN_ROBOTS`` robots).
        """
        if method not in SAFETY_METHODS:
            raise ValueError(f"method: expected one of {SAFETY_METHODS}, got {method!r}")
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
        tree = None
        if method == "neighbours" or (method == "auto" and k > NEIGHBOUR_MIN_ROBOTS):
            tree = _tree(P)
            if tree is None and method == "neighbours":
                raise ValueError("method: 'neighbours' needs scipy and finite poses")
        if tree is not None:
            # the field is zero beyond pair_influence: only those pairs push (O(k log k))
            pairs = neighbour_pairs(P, self.pair_influence, tree)
            if len(pairs):
                i, j = pairs[:, 0], pairs[:, 1]
                diff = P[i] - P[j]
                d = np.hypot(diff[:, 0], diff[:, 1])
                n = diff / np.maximum(d, 1e-9)[:, None]
                push = self._firas(d, self.min_distance, self.pair_influence)[:, None] * n
                np.add.at(v, i, push)
                np.add.at(v, j, -push)
                room = min(room, float(np.clip((d.min() - self.min_distance)
                                               / (self.pair_influence - self.min_distance),
                                               0, 1)))
        elif k > 1:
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

    def cluster_term(self, cluster: Cluster, solver: str = "auto"):
        """Cluster-space extra term: ``v_rep`` mapped into ``u`` with the shape-keeping weight.

        See the module docstring for the weighted least-squares map, and
        :func:`shape_keeping_command` for ``solver``. Use it in
        ``ClusterController(..., extra_terms=[field.cluster_term(cluster)])``.
        """
        shape = np.array([k == "shape" for k in cluster.kinds])
        mu0 = float(self.shape_penalty)
        if solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")

        def avoidance(ctx) -> NDArray:
            R = ctx.R_hat
            v, room = self.robot_velocity(R, cluster.m)
            if not v.any():
                return np.zeros(cluster.size)
            try:
                return shape_keeping_command(cluster, ctx.C_hat, v, shape,
                                             mu0 * room * room, solver)
            except ValueError:
                return np.zeros(cluster.size)

        avoidance.space = "cluster"  # type: ignore[attr-defined]
        return avoidance


SOLVERS = ("auto", "dense", "sparse")
# Above this many cluster variables (200 planar robots) "auto" takes the sparse solve where the
# cluster offers a sparse J^-1; below it the dense normal equations are cheaper.
SPARSE_MIN_SIZE = 600
DENSE_DEGREE = 16  # rows of the sparse system with more entries are eliminated last


def shape_keeping_command(cluster: Cluster, C: ArrayLike, v: ArrayLike, shape: ArrayLike,
                          mu: float, solver: str = "auto") -> NDArray[np.float64]:
    """``u = argmin |A u - v|^2 + mu |u_S|^2`` with ``A = J^-1(C)`` (the module doc's map).

    Parameters
    ----------
    cluster : Cluster
    C : array_like, shape (N,)
        Cluster pose.
    v : array_like, shape (N,)
        Robot-space velocity to realise.
    shape : array_like of bool, shape (N,)
        Which cluster variables are shape (penalised by ``mu``).
    mu : float
        Shape penalty (>= 0). A 1e-9 minimum-norm regulariser on every variable keeps the
        problem well posed near singular shapes.
    solver : {"auto", "dense", "sparse"}
        ``"dense"``: the normal equations ``(A^T A + diag(mu S) + 1e-9 I) u = A^T v`` on the
        dense ``A`` (the reference). ``"sparse"``: the same equations as the sparse
        symmetric system ``[[I, A], [A^T, -D]] [r; u] = [v; 0]`` (``r = v - A u``, ``D`` the
        diagonal of penalties), with the cluster's ``inverse_jacobian_sparse`` (O(n)
        nonzeros for ``planar``) and SuperLU, never forming a dense (N x N) array.
        ``"auto"``: sparse for clusters offering it with at least ``SPARSE_MIN_SIZE``
        variables (and scipy installed), else dense.

    Raises
    ------
    ValueError
        Where ``J^-1`` is undefined (singular ``C``), or ``"sparse"`` for a cluster without a
        sparse ``J^-1``.
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
    v = np.asarray(v, dtype=float)
    penalty = np.where(np.asarray(shape, dtype=bool), float(mu), 0.0) + 1e-9
    sparse_ji = getattr(cluster, "inverse_jacobian_sparse", None)
    if solver == "auto":
        solver = "dense"
        if sparse_ji is not None and cluster.size >= SPARSE_MIN_SIZE:
            try:
                import scipy.sparse  # noqa: F401
                solver = "sparse"
            except ImportError:
                pass
    if solver == "sparse":
        if sparse_ji is None:
            raise ValueError(f"solver: cluster {cluster.name!r} offers no sparse J^-1; "
                             "use 'dense'")
        from scipy.sparse import bmat, diags, identity
        from scipy.sparse.linalg import splu

        A = sparse_ji(C)
        N = cluster.size
        K = bmat([[identity(N), A], [A.T, diags(-penalty)]], format="csc")
        # K is quasi-definite (I and -D, D > 0), so it factors without pivoting in any
        # symmetric order. The order: every sparse row first, the few dense ones (for
        # planar: the centroid and thc columns, robot n's rows, which touch every robot)
        # last, so eliminating the rest fills in only among those: O(n) fill.
        dense = np.diff(K.indptr) > DENSE_DEGREE
        order = np.concatenate([np.flatnonzero(~dense), np.flatnonzero(dense)])
        lu = splu(K[order][:, order].tocsc(), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
        x = np.empty(2 * N)
        x[order] = lu.solve(np.concatenate([v, np.zeros(N)])[order])
        if not np.isfinite(x).all():
            raise ValueError("C: the sparse solve failed (singular J^-1)")
        return x[N:]
    A = cluster.inverse_jacobian(C)
    H = A.T @ A + np.diag(np.where(np.asarray(shape, dtype=bool), float(mu), 0.0))
    H += 1e-9 * np.eye(cluster.size)
    return np.linalg.solve(H, A.T @ v)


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
    method : {"auto", "all-pairs", "neighbours"}
        ``"all-pairs"``: the plain loops over every pair of robots (the reference).
        ``"neighbours"``: the same passes, compiled (:func:`safety_passes`), over the pairs
        a spatial index finds within the radius of :meth:`pair_radius`, which no pair farther
        apart can enter: the same corrections in the same order, so the same velocities.
        ``"auto"``: neighbours above ``NEIGHBOUR_MIN_ROBOTS`` robots (with scipy), else all
        pairs.
    points : callable, optional
        The points the constraints hold on, ``points(R) -> (k, 2)``, whose velocity is the
        commanded one: None for the robots' centres (holonomic robots); for
        differential-drive robots their look-ahead points (the point the command drives;
        the centre trails it by the look-ahead distance ``L``, so centres keep
        ``min_distance - 2 L`` and obstacle clearance ``margin - L``).
    """

    obstacles: Sequence[Obstacle] = field(default_factory=tuple)
    min_distance: float = 1.0
    robot_radius: float = ROBOT_RADIUS
    margin: float = 0.05
    gamma: float = 1.0
    buffer: float = 0.1
    passes: int = 4
    method: str = "auto"
    points: Any = None
    active: int = 0  # constraints corrected at the last call (for logs)

    def __post_init__(self) -> None:
        if self.method not in SAFETY_METHODS:
            raise ValueError(f"method: expected one of {SAFETY_METHODS}, got {self.method!r}")

    def pair_radius(self, speed: float) -> float:
        """Distance beyond which a pair of robots can never be corrected while every robot's
        speed stays at most ``speed`` (m/s).

        A pair at distance ``d`` is corrected only if its closing rate ``n . (V_i - V_j)``,
        at least ``-2 speed``, is below ``-gamma (d - min_distance - buffer)``; so only if
        ``d < min_distance + buffer + 2 speed / gamma``. The radius returned is that bound
        widened by a relative and an absolute 1e-9 against rounding.
        """
        return (self.min_distance + self.buffer + 2.0 * speed / self.gamma) * (1 + 1e-9) + 1e-9

    def apply(self, R: ArrayLike, dR: ArrayLike, m: int = 3) -> NDArray:
        """Corrected robot velocities (N,), world frame."""
        P = _positions(R, m) if self.points is None else np.asarray(self.points(R), float)
        V = np.array(dR, dtype=float).reshape(-1, m)
        k = len(P)
        g = self.gamma
        obs = []
        for ob in self.obstacles:
            sd, n = ob.signed_distance(P)
            obs.append((sd - self.robot_radius - self.margin - self.buffer, n))
        method = self.method
        tree = None
        if method != "all-pairs" and (method == "neighbours" or k > NEIGHBOUR_MIN_ROBOTS):
            tree = _tree(P) if np.isfinite(V).all() else None
            if tree is None and method == "neighbours":
                raise ValueError("method: 'neighbours' needs scipy and finite poses and "
                                 "velocities")
        if tree is not None:
            return self._apply_neighbours(P, V, obs, tree)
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

    def _apply_neighbours(self, P: NDArray, V: NDArray, obs: list, tree: Any) -> NDArray:
        # The passes over the neighbour pairs within pair_radius(speed), where speed bounds
        # every robot's speed *during* the passes (a correction can speed a robot up): the
        # kernel reports the largest speed it saw, and a run that exceeded the bound is redone
        # with a wider radius (at the latest once the radius spans the whole swarm).
        P = np.ascontiguousarray(P)
        k = len(P)
        H = np.ascontiguousarray([h for h, _ in obs], dtype=float).reshape(len(obs), k)
        Nrm = np.ascontiguousarray([n for _, n in obs], dtype=float).reshape(len(obs), k, 2)
        span = float(np.hypot(*(P.max(axis=0) - P.min(axis=0))))
        speed = float(np.sqrt((V[:, 0] ** 2 + V[:, 1] ** 2).max()))
        kernel = _safety_kernel()
        while True:
            radius = self.pair_radius(speed)
            pairs = neighbour_pairs(P, radius, tree)
            W = V.copy()
            count, peak2 = kernel(P, W, np.ascontiguousarray(pairs[:, 0]),
                                  np.ascontiguousarray(pairs[:, 1]), H, Nrm, float(self.gamma),
                                  float(self.min_distance), float(self.buffer),
                                  int(self.passes))
            peak = math.sqrt(peak2)
            if peak <= speed or radius > span:
                break
            speed = 2.0 * peak
        self.active = int(count)
        return W.reshape(-1)


SAFETY_METHODS = ("auto", "all-pairs", "neighbours")


def safety_passes(P: NDArray, V: NDArray, I: NDArray, J: NDArray, H: NDArray, Nrm: NDArray,
                  gamma: float, min_distance: float, buffer: float,
                  passes: int) -> tuple[int, float]:
    """The :class:`SafetyFilter`'s Gauss-Seidel passes over the pairs ``(I[p], J[p])``.

    Plain Python in the subset numba compiles (:func:`_safety_kernel`); the same arithmetic,
    in the same order, as the all-pairs loops of :meth:`SafetyFilter.apply`, over the given
    pairs only, then over the obstacle clearances ``H`` (o, k) with outward normals ``Nrm``
    (o, k, 2). Corrects ``V`` (k, >= 2) in place. Returns the number of corrections and the
    largest squared planar speed any robot had during the passes.
    """
    k = P.shape[0]
    peak = 0.0
    for i in range(k):
        s = V[i, 0] * V[i, 0] + V[i, 1] * V[i, 1]
        if s > peak:
            peak = s
    count = 0
    for _ in range(passes):
        changed = False
        for p in range(I.shape[0]):
            i = I[p]
            j = J[p]
            dx = P[i, 0] - P[j, 0]
            dy = P[i, 1] - P[j, 1]
            d = math.hypot(dx, dy)
            if d < 1e-9:
                continue
            nx = dx / d
            ny = dy / d
            rate = nx * (V[i, 0] - V[j, 0]) + ny * (V[i, 1] - V[j, 1])
            need = -gamma * (d - min_distance - buffer)
            if rate < need - 1e-12:
                delta = need - rate
                V[i, 0] += 0.5 * delta * nx
                V[i, 1] += 0.5 * delta * ny
                V[j, 0] -= 0.5 * delta * nx
                V[j, 1] -= 0.5 * delta * ny
                changed = True
                count += 1
                s = V[i, 0] * V[i, 0] + V[i, 1] * V[i, 1]
                if s > peak:
                    peak = s
                s = V[j, 0] * V[j, 0] + V[j, 1] * V[j, 1]
                if s > peak:
                    peak = s
        for o in range(H.shape[0]):
            for i in range(k):
                nx = Nrm[o, i, 0]
                ny = Nrm[o, i, 1]
                rate = nx * V[i, 0] + ny * V[i, 1]
                need = -gamma * H[o, i]
                if rate < need - 1e-12:
                    delta = need - rate
                    V[i, 0] += delta * nx
                    V[i, 1] += delta * ny
                    changed = True
                    count += 1
                    s = V[i, 0] * V[i, 0] + V[i, 1] * V[i, 1]
                    if s > peak:
                        peak = s
        if not changed:
            break
    return count, peak


_SAFETY_KERNEL: list[Any] = []


def _safety_kernel() -> Any:
    """:func:`safety_passes` compiled by numba (cached on disk), or itself without numba."""
    if not _SAFETY_KERNEL:
        from clusterspace.kinematics.cluster import jit_kernel

        _SAFETY_KERNEL.append(jit_kernel(safety_passes) or safety_passes)
    return _SAFETY_KERNEL[0]
