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

    def _conditionn(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact condition number of J^-1 in O(n) time and memory, from the structure.

        Write ``A = J^-1`` with the robots' positions seen in the cluster frame (an orthogonal
        change of robot coordinates, which keeps singular values). Its columns are:

        * ``xc``, ``yc``: every robot moves by the same unit vector; orthogonal to all other
          columns (those leave the centroid still), singular value ``sqrt(n)`` twice;
        * ``phi_j``: robot j turns, nothing else (unit vectors of the heading rows);
        * shape variables ``s``: ``B e_s``, robot ``i(s)`` moves by ``e_x`` or ``e_y`` and
          robot n by the opposite, so ``B^T B = I + e_x e_x^T + e_y e_y^T`` with ``e_x``
          (``e_y``) the indicator of the along-x (along-y) shape variables;
        * ``thc``: every heading turns, positions move by ``p`` (robot 1 by ``(0, d)``, robot
          i by ``(-v_i, u_i)``, robot n keeps the centroid).

        ``A^T A`` is therefore the identity except on the span of ``e_thc``, the ``phi``
        block's ones, ``e_x``, ``e_y`` and ``q = B^T p``, which it keeps invariant. An
        orthonormal basis of the image of that span is found in closed form, so the nonzero
        part of A there is a 5 x 5 triangular matrix; its singular values, ``sqrt(n)`` and 1
        are all of A's. Accuracy is that of a dense SVD (nothing is squared); the tests
        compare it with :meth:`Cluster._conditionn` on the dense J^-1.
        """
        n = self.n
        if n < 3:
            return super()._conditionn(C)
        _, _, _, d, uv = self._split_c(C)
        lead = C.shape[:-1]
        # p: robot velocities for a unit thc rate, cluster frame, robots 1 .. n as (n, 2)
        p = np.empty(lead + (n, 2))
        p[..., 0, 0], p[..., 0, 1] = 0.0, d
        p[..., 1 : n - 1, 0], p[..., 1 : n - 1, 1] = -uv[..., 1], uv[..., 0]
        p[..., n - 1, :] = -p[..., : n - 1, :].sum(axis=-2)
        # q = B^T p over the shape variables, as (n-1, 2): row 0 is d (x only), rows i the
        # (u_i, v_i); the (0, y) slot stands for no variable and stays 0
        q = p[..., : n - 1, :] - p[..., n - 1 : n, :]
        q[..., 0, 1] = 0.0
        a = q[..., :, 0].sum(axis=-1)  # q . e_x
        b = q[..., :, 1].sum(axis=-1)  # q . e_y
        q_perp = q.copy()
        q_perp[..., :, 0] -= (a / (n - 1))[..., None]
        q_perp[..., 1:, 1] -= (b / (n - 2))[..., None]
        g = np.sqrt((q_perp**2).sum(axis=(-2, -1)))
        # r: p minus its projection on the orthogonal B e_x, B e_y, B q_perp (image of B);
        # B maps shape coordinates w (as q) to robot moves: robots 1 .. n-1 by w, n by -sum
        w = q_perp.copy()
        w[..., :, 0] += (a / (n * (n - 1)))[..., None]
        w[..., 1:, 1] += (b / ((n - 1) * (n - 2)))[..., None]
        r = p.copy()
        r[..., : n - 1, :] -= w
        r[..., n - 1, :] += w.sum(axis=-2)
        # A on the invariant part, in orthonormal coordinates: columns e_phi-ones/sqrt(n),
        # B e_x/sqrt(n-1), B e_y/sqrt(n-2), B q_perp/g and e_thc
        T = np.zeros(lead + (5, 5))
        T[..., 0, 0] = 1.0
        T[..., 1, 1] = np.sqrt(n)
        T[..., 2, 2] = np.sqrt(n - 1)
        T[..., 3, 3] = 1.0
        T[..., 0, 4] = np.sqrt(n)
        T[..., 1, 4] = a / np.sqrt(n * (n - 1))
        T[..., 2, 4] = b / np.sqrt((n - 1) * (n - 2))
        T[..., 3, 4] = g
        T[..., 4, 4] = np.sqrt((r**2).sum(axis=(-2, -1)))
        s = np.linalg.svd(T, compute_uv=False)
        hi = np.maximum(s[..., 0], np.sqrt(n))
        lo = np.minimum(s[..., -1], 1.0)
        with np.errstate(divide="ignore"):
            cond = hi / lo
        return np.where(np.isfinite(C).all(axis=-1) & (d != 0), cond, np.inf)
