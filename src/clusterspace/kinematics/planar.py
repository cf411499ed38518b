"""``planar``: any number n >= 2 of planar robots, in O(n) time and memory.

Cluster frame: origin at the centroid of the robots, x axis pointing at robot 1 (as in the
paper's two- and three-robot clusters). Cluster vector, ``N = 3n`` entries::

    (xc, yc, thc, phi1, ..., phin, d, u2, v2, ..., u{n-1}, v{n-1})

* ``xc, yc``: centroid (position); ``thc``: direction from the centroid to robot 1
  (orientation);
* ``phi_i = theta_i - thc``: robot i's heading relative to the cluster frame (relative);
* ``d``: distance from the centroid to robot 1 (shape; for n = 2 it is half the separation,
  the paper's ``d``);
* ``u_i, v_i``: coordinates of robot i (i = 2 ... n-1) in the cluster frame (shape).
  Robot n's position follows from the centroid.

That is 2 + 1 + n + (1 + 2(n - 2)) = 3n variables, with the shape count 2(n-1) - 1 of the
paper's Eq. 5. Singular configuration: ``d = 0`` (robot 1 at the centroid), where ``thc`` is
undefined. Every map is written out per robot, so ``forward``, ``inverse``,
``cluster_velocity`` and ``robot_velocity`` cost O(n); ``jacobian`` and ``inverse_jacobian``
form dense (3n x 3n) matrices on request, and ``condition`` takes an SVD of one (O(n^3)).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from clusterspace.kinematics.cluster import Cluster, Variable

__all__ = ["PlanarCluster", "planar_variables"]


def planar_variables(n: int) -> tuple[tuple[Variable, ...], tuple[Variable, ...]]:
    """Robot and cluster variables of the ``planar`` cluster with ``n`` robots."""
    robot = []
    for i in range(1, n + 1):
        robot += [
            Variable(f"x{i}", "translation", "m"),
            Variable(f"y{i}", "translation", "m"),
            Variable(f"th{i}", "rotation", "rad", "heading"),
        ]
    cluster = [
        Variable("xc", "position", "m", doc="centroid, east"),
        Variable("yc", "position", "m", doc="centroid, north"),
        Variable("thc", "orientation", "rad", "heading", "direction from centroid to robot 1"),
    ]
    cluster += [
        Variable(f"phi{i}", "relative", "rad", "negate", f"heading of robot {i} minus thc")
        for i in range(1, n + 1)
    ]
    cluster.append(Variable("d", "shape", "m", doc="distance from centroid to robot 1"))
    for i in range(2, n):
        cluster += [
            Variable(f"u{i}", "shape", "m", doc=f"robot {i} along the cluster x axis"),
            Variable(f"v{i}", "shape", "m", doc=f"robot {i} along the cluster y axis"),
        ]
    return tuple(robot), tuple(cluster)


class PlanarCluster(Cluster):
    """The ``planar`` built-in for ``n >= 2`` robots (see the module docstring).

    Parameters
    ----------
    n : int
        Number of robots, at least 2.
    convention : {"enu", "compass"}
        Angle convention of inputs and outputs.
    """

    def __init__(self, n: int, convention: str = "enu") -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
            raise ValueError(f"n: expected an integer number of robots >= 2, got {n!r}")
        n = int(n)
        robot, cluster = planar_variables(n)
        super().__init__(
            "planar",
            robot,
            cluster,
            n=n,
            m=3,
            p=2,
            r=1,
            doc=__doc__.split("\n\n", 1)[1].split("\nThat is")[0],
            singularities=("d = 0: robot 1 at the centroid (thc undefined)",),
            convention=convention,
        )

    # Index helpers: the shape block after the n relative variables.
    def _split_c(self, C: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        n = self.n
        c = C[..., 0:2]
        thc = C[..., 2]
        phi = C[..., 3 : 3 + n]
        d = C[..., 3 + n]
        uv = C[..., 4 + n :].reshape(C.shape[:-1] + (n - 2, 2))
        return c, thc, phi, d, uv

    def _forwardn(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        n = self.n
        P = R.reshape(R.shape[:-1] + (n, 3))
        xy, th = P[..., :2], P[..., 2]
        c = xy.mean(axis=-2)
        v = xy[..., 0, :] - c
        thc = np.arctan2(v[..., 1], v[..., 0])
        d = np.hypot(v[..., 0], v[..., 1])
        cth, sth = np.cos(thc)[..., None], np.sin(thc)[..., None]
        rel = xy[..., 1 : n - 1, :] - c[..., None, :]
        u = cth * rel[..., 0] + sth * rel[..., 1]
        w = -sth * rel[..., 0] + cth * rel[..., 1]
        out = np.empty(R.shape)
        out[..., 0:2] = c
        out[..., 2] = thc
        out[..., 3 : 3 + n] = th - thc[..., None]
        out[..., 3 + n] = d
        out[..., 4 + n :] = np.stack([u, w], axis=-1).reshape(R.shape[:-1] + (2 * (n - 2),))
        return out

    def _inversen(self, C: NDArray[np.float64], guess: NDArray | None = None) -> NDArray:
        n = self.n
        c, thc, phi, d, uv = self._split_c(C)
        cth, sth = np.cos(thc), np.sin(thc)
        xy = np.empty(C.shape[:-1] + (n, 2))
        xy[..., 0, 0] = c[..., 0] + d * cth
        xy[..., 0, 1] = c[..., 1] + d * sth
        ct, st = cth[..., None], sth[..., None]
        xy[..., 1 : n - 1, 0] = c[..., None, 0] + ct * uv[..., 0] - st * uv[..., 1]
        xy[..., 1 : n - 1, 1] = c[..., None, 1] + st * uv[..., 0] + ct * uv[..., 1]
        xy[..., n - 1, :] = n * c - xy[..., : n - 1, :].sum(axis=-2)
        out = np.empty(C.shape)
        P = out.reshape(C.shape[:-1] + (n, 3))
        P[..., :2] = xy
        P[..., 2] = thc[..., None] + phi
        return out

    def _cluster_velocityn(self, R: NDArray, dR: NDArray) -> NDArray[np.float64]:
        n = self.n
        P = R.reshape(R.shape[:-1] + (n, 3))
        dP = dR.reshape(dR.shape[:-1] + (n, 3))
        xy, dxy = P[..., :2], dP[..., :2]
        c, dc = xy.mean(axis=-2), dxy.mean(axis=-2)
        v, dv = xy[..., 0, :] - c, dxy[..., 0, :] - dc
        d2 = v[..., 0] ** 2 + v[..., 1] ** 2
        d = np.sqrt(d2)
        dthc = (v[..., 0] * dv[..., 1] - v[..., 1] * dv[..., 0]) / d2
        dd = (v[..., 0] * dv[..., 0] + v[..., 1] * dv[..., 1]) / d
        cth, sth = (v[..., 0] / d)[..., None], (v[..., 1] / d)[..., None]
        rel = xy[..., 1 : n - 1, :] - c[..., None, :]
        drel = dxy[..., 1 : n - 1, :] - dc[..., None, :]
        u = cth * rel[..., 0] + sth * rel[..., 1]
        w = -sth * rel[..., 0] + cth * rel[..., 1]
        # d/dt of R(thc)^T rel = R^T drel - dthc * S (u, w), with S the 90 degree rotation.
        du = cth * drel[..., 0] + sth * drel[..., 1] + dthc[..., None] * w
        dw = -sth * drel[..., 0] + cth * drel[..., 1] - dthc[..., None] * u
        out = np.empty(R.shape)
        out[..., 0:2] = dc
        out[..., 2] = dthc
        out[..., 3 : 3 + n] = dP[..., 2] - dthc[..., None]
        out[..., 3 + n] = dd
        out[..., 4 + n :] = np.stack([du, dw], axis=-1).reshape(R.shape[:-1] + (2 * (n - 2),))
        return out

    def _robot_velocityn(self, C: NDArray, dC: NDArray) -> NDArray[np.float64]:
        n = self.n
        _, thc, _, d, uv = self._split_c(C)
        dc, dthc, dphi, dd, duv = self._split_c(dC)
        cth, sth = np.cos(thc), np.sin(thc)
        dxy = np.empty(C.shape[:-1] + (n, 2))
        # r1 = c + d e(thc)
        dxy[..., 0, 0] = dc[..., 0] + dd * cth - d * dthc * sth
        dxy[..., 0, 1] = dc[..., 1] + dd * sth + d * dthc * cth
        # r_i = c + R(thc) (u, v)
        ct, st, dt = cth[..., None], sth[..., None], dthc[..., None]
        u, w = uv[..., 0], uv[..., 1]
        du, dw = duv[..., 0], duv[..., 1]
        dxy[..., 1 : n - 1, 0] = dc[..., None, 0] + ct * du - st * dw + dt * (-st * u - ct * w)
        dxy[..., 1 : n - 1, 1] = dc[..., None, 1] + st * du + ct * dw + dt * (ct * u - st * w)
        dxy[..., n - 1, :] = n * dc - dxy[..., : n - 1, :].sum(axis=-2)
        out = np.empty(C.shape)
        P = out.reshape(C.shape[:-1] + (n, 3))
        P[..., :2] = dxy
        P[..., 2] = dthc[..., None] + dphi
        if np.any(d == 0):
            # thc (hence every rotated term) is undefined at d = 0: report, do not guess.
            out[d == 0] = np.nan
        return out

    def _jacobiann(self, R: NDArray[np.float64]) -> NDArray[np.float64]:
        eye = np.eye(self.size)
        Rb = np.broadcast_to(R[..., None, :], R.shape[:-1] + (self.size, self.size))
        # Row k of the result is J e_k, i.e. column k of J.
        return np.swapaxes(self._cluster_velocityn(Rb, np.broadcast_to(eye, Rb.shape)), -1, -2)

    def _inverse_jacobiann(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        eye = np.eye(self.size)
        Cb = np.broadcast_to(C[..., None, :], C.shape[:-1] + (self.size, self.size))
        return np.swapaxes(self._robot_velocityn(Cb, np.broadcast_to(eye, Cb.shape)), -1, -2)
