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
form dense (3n x 3n) matrices on request; ``condition`` is exact and O(n) from the structure.

Two paths compute ``forward``, ``inverse``, ``robot_velocity`` and ``condition``: the batched
numpy methods (``_forwardn`` and the like, the reference) and, for one configuration (a 1-D
float64 contiguous array, ENU convention), plain-Python loops over the robots compiled by numba
(:func:`planar_forward_into`, :func:`planar_inverse_into`, :func:`planar_robot_velocity_into`,
:func:`planar_condition`),
which ``tests/test_planar_kernels.py`` compares with the reference. :attr:`PlanarCluster.backend`
says which one a cluster's 1-D calls take.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import is_float64 as _f64
from clusterspace.base import wrap_angle_float
from clusterspace.kinematics.cluster import (
    _SINGULAR_COND,
    Cluster,
    Variable,
    code_digest,
    jit_kernel,
    matrix_of_map,
)

__all__ = [
    "OneConfiguration",
    "PlanarCluster",
    "planar_condition",
    "planar_extreme_eigenvalues",
    "planar_fixed_kernels",
    "planar_forward_into",
    "planar_inverse_into",
    "planar_kernels",
    "planar_robot_velocity_into",
    "planar_variables",
]

BACKENDS = ("auto", "numba", "numpy")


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
    backend : {"auto", "numba", "numpy"}
        What ``forward``, ``inverse``, ``robot_velocity`` and ``condition`` of one ENU
        configuration (a 1-D float64 contiguous array) run: the compiled kernels
        (``"numba"``; ``ValueError`` without numba or with ``CLUSTERSPACE_JIT=0``), the numpy
        reference (``"numpy"``), or the kernels where numba is available (``"auto"``).
        Batches, other inputs and the compass convention always take the numpy path. The
        choice made is :attr:`backend`.

    Examples
    --------
    >>> import numpy as np
    >>> cl = PlanarCluster(4)
    >>> C = cl.forward(np.arange(12.0))
    >>> ref = PlanarCluster(4, backend="numpy")
    >>> bool(np.allclose(C, ref.forward(np.arange(12.0)), rtol=1e-12, atol=1e-12))
    True
    """

    def __init__(self, n: int, convention: str = "enu", backend: str = "auto") -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
            raise ValueError(f"n: expected an integer number of robots >= 2, got {n!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
        n = int(n)
        # the compiled kernels: None until first needed (numba imported then), False for none
        self._kernels: Any = False if backend == "numpy" else None
        if backend == "numba" and self._load_kernels() is False:
            raise ValueError("backend: 'numba' needs numba (pip install numba), "
                             "and CLUSTERSPACE_JIT not set to 0")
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

    @property
    def backend(self) -> str:
        """``"numba"`` if one ENU configuration takes the compiled kernels, else ``"numpy"``."""
        kernels = self._kernels
        if kernels is None:
            kernels = self._load_kernels()
        return "numba" if kernels and self._conv is None else "numpy"

    def _load_kernels(self) -> Any:
        kernels = planar_kernels()
        self._kernels = kernels if kernels is not None else False
        return self._kernels

    # ------------------------------------------------------------ public API, compiled path
    # One ENU configuration as a 1-D float64 contiguous array takes a compiled kernel; when it
    # reports a problem (NaN or inf, d = 0) or for any other input the general path of
    # :class:`Cluster` runs, which validates fully and raises naming what is wrong. (The
    # dtype test falls back on ``==``: arrays from numba kernels loaded from numba's cache
    # carry a float64 dtype that is equal to, but not, numpy's singleton.)
    def forward(self, R: ArrayLike) -> NDArray[np.float64]:
        """Forward position kinematics, KIN: :meth:`Cluster.forward`, compiled for one
        configuration (:attr:`backend`)."""
        if (type(R) is np.ndarray and R.shape == (self.size,) and self._conv is None
                and _f64(R) and R.flags.c_contiguous):
            kernels = self._kernels
            if kernels is None:
                kernels = self._load_kernels()
            if kernels:
                out = np.empty(self.size)
                if kernels.forward_into(R, out):
                    return out
        return super().forward(R)

    def inverse(self, C: ArrayLike, guess: ArrayLike | None = None) -> NDArray[np.float64]:
        """Inverse position kinematics, INVKIN: :meth:`Cluster.inverse`, compiled for one
        configuration (:attr:`backend`; the closed form ignores ``guess``)."""
        if (type(C) is np.ndarray and C.shape == (self.size,) and self._conv is None
                and _f64(C) and C.flags.c_contiguous):
            kernels = self._kernels
            if kernels is None:
                kernels = self._load_kernels()
            if kernels:
                out = np.empty(self.size)
                if kernels.inverse_into(C, out):
                    return out
        return super().inverse(C, guess)

    def robot_velocity(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """Robot velocity ``J^-1(C) dC`` in O(n): :meth:`Cluster.robot_velocity`, compiled for
        one configuration (:attr:`backend`)."""
        size = self.size
        if (type(C) is np.ndarray and type(dC) is np.ndarray and C.shape == (size,)
                and dC.shape == (size,) and self._conv is None
                and _f64(C) and _f64(dC)
                and C.flags.c_contiguous and dC.flags.c_contiguous):
            kernels = self._kernels
            if kernels is None:
                kernels = self._load_kernels()
            if kernels:
                out = np.empty(size)
                if kernels.robot_velocity_into(C, dC, out):
                    return out
        return super().robot_velocity(C, dC)

    def condition(self, C: ArrayLike) -> NDArray[np.float64] | float:
        """2-norm condition number of ``J^-1(C)``, exact and O(n): :meth:`Cluster.condition`,
        compiled for one configuration (:attr:`backend`)."""
        if (type(C) is np.ndarray and C.shape == (self.size,) and self._conv is None
                and _f64(C) and C.flags.c_contiguous):
            kernels = self._kernels
            if kernels is None:
                kernels = self._load_kernels()
            if kernels:
                cond = kernels.condition(C)
                if cond == cond:  # NaN: non-finite input, which the general path names
                    return cond
        return super().condition(C)

    def one_configuration(self) -> OneConfiguration:
        """This cluster's one-configuration maps as one compiled call each over buffers
        allocated once (:class:`OneConfiguration`): the control tick's path.

        Examples
        --------
        >>> import numpy as np
        >>> kin = PlanarCluster(12).one_configuration()
        >>> C = kin.forward(np.arange(36.0))
        >>> C is kin.C
        True
        """
        k = None if self._kernels is False else planar_fixed_kernels()
        if k is None:
            return OneConfiguration(self, None, None, None)
        return OneConfiguration(self, k.forward_into, k.inverse_into, k.robot_velocity_into,
                                forward_robot_velocity=k.forward_robot_velocity_into)

    def inverse_jacobian_sparse(self, C: ArrayLike) -> Any:
        """``J^-1(C)`` as a ``scipy.sparse`` CSR matrix, built in O(n) (ENU convention).

        The same matrix as :meth:`inverse_jacobian`, without forming the dense (3n x 3n)
        array: about 12 n nonzeros. Column ``xc`` (``yc``) moves every robot by ``e_x``
        (``e_y``); ``phi_i`` turns robot i; a shape variable moves its robot and, opposite,
        robot n (which keeps the centroid); ``thc`` turns every heading and moves every
        position by ``p``. Needs scipy (the ``sim`` extra).

        Raises
        ------
        ValueError
            For a shape other than (3n,), NaN or inf, ``d = 0`` (singular), or the compass
            convention.
        """
        from scipy.sparse import csr_matrix

        if self._conv is not None:
            raise ValueError("inverse_jacobian_sparse: ENU clusters only (convention='enu')")
        C = np.asarray(C, dtype=float)
        n, size = self.n, self.size
        if C.shape != (size,):
            raise ValueError(f"C: expected shape ({size},), got {C.shape}")
        if not np.isfinite(C).all():
            raise ValueError("C: expected finite values")
        _, thc, _, d, uv = self._split_c(C)
        if d == 0:
            raise ValueError("C: singular at d = 0 (robot 1 at the centroid)")
        ct, st = math.cos(thc), math.sin(thc)
        u, w = uv[:, 0], uv[:, 1]
        mid = np.arange(1, n - 1)  # robots 2 .. n-1 (0-based)
        ku = 2 + n + 2 * mid  # their u column; v is the next
        last = n - 1
        thx = np.concatenate(([-d * st], -st * u - ct * w))  # thc column, x rows 1 .. n-1
        thy = np.concatenate(([d * ct], ct * u - st * w))
        rows, cols, vals = [], [], []

        def put(r: Any, c: Any, v: Any) -> None:
            r, c, v = np.broadcast_arrays(np.asarray(r), np.asarray(c), np.asarray(v, float))
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(v.ravel())

        every = np.arange(n)
        put(3 * every, 0, 1.0)  # xc
        put(3 * every + 1, 1, 1.0)  # yc
        put(3 * every + 2, 2, 1.0)  # thc turns every heading
        put(3 * every + 2, 3 + every, 1.0)  # phi_i
        head = np.arange(n - 1)
        put(3 * head, 2, thx)
        put(3 * head + 1, 2, thy)
        put(3 * last, 2, -thx.sum())
        put(3 * last + 1, 2, -thy.sum())
        put([0, 1, 3 * last, 3 * last + 1], 3 + n, [ct, st, -ct, -st])  # d
        put(3 * mid, ku, ct)  # u_i, v_i: robot i, and robot n opposite
        put(3 * mid, ku + 1, -st)
        put(3 * mid + 1, ku, st)
        put(3 * mid + 1, ku + 1, ct)
        put(3 * last, ku, -ct)
        put(3 * last, ku + 1, st)
        put(3 * last + 1, ku, -st)
        put(3 * last + 1, ku + 1, -ct)
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(size, size))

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
        return matrix_of_map(self._cluster_velocityn, R, self.size)

    def _inverse_jacobiann(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        return matrix_of_map(self._robot_velocityn, C, self.size)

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
        part of A there is a 5 x 5 upper triangular matrix ``T``; its singular values,
        ``sqrt(n)`` and 1 are all of A's. (For n = 2 there are no along-y shape variables and
        ``q_perp = 0``: those two rows and columns of ``T`` stand as the identity, whose
        singular values 1 never set the extremes.)

        Near the singular set ``d -> 0`` the smallest singular value is found without
        cancellation: the part ``r`` of ``p`` outside the image of B is robot 1 moving by
        ``(0, d)`` and every other robot by ``(0, -d / (n-1))``, so ``T[4, 4] = |r| = |d|
        sqrt(n / (n-1))`` and ``det T = n |d|``; the other four singular values are at least 1
        (interlacing: ``T T^T`` is ``diag(1, n, n-1, 1, 0)`` plus a rank-one term), so the
        SVD finds them to rounding and the smallest is ``n |d|`` over their product. The
        condition number is therefore accurate to rounding at any ``d``, not only to
        ``eps * kappa`` as a dense SVD; the tests compare it with :meth:`Cluster._conditionn`
        on the dense J^-1 and with the compiled :func:`planar_condition`.
        """
        n = self.n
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
        b = q[..., :, 1].sum(axis=-1)  # q . e_y (0 for n = 2)
        q_perp = q.copy()
        q_perp[..., :, 0] -= (a / (n - 1))[..., None]
        if n > 2:
            q_perp[..., 1:, 1] -= (b / (n - 2))[..., None]
        g = np.sqrt((q_perp**2).sum(axis=(-2, -1)))
        # A on the invariant part, in orthonormal coordinates: columns e_phi-ones/sqrt(n),
        # B e_x/sqrt(n-1), B e_y/sqrt(n-2), B q_perp/g and e_thc
        T = np.zeros(lead + (5, 5))
        T[..., 0, 0] = 1.0
        T[..., 1, 1] = np.sqrt(n)
        T[..., 2, 2] = np.sqrt(n - 1) if n > 2 else 1.0
        T[..., 3, 3] = 1.0
        T[..., 0, 4] = np.sqrt(n)
        T[..., 1, 4] = a / np.sqrt(n * (n - 1))
        if n > 2:
            T[..., 2, 4] = b / np.sqrt((n - 1) * (n - 2))
        T[..., 3, 4] = g
        T[..., 4, 4] = np.abs(d) * np.sqrt(n / (n - 1))
        s = np.linalg.svd(T, compute_uv=False)
        hi = np.maximum(s[..., 0], np.sqrt(n))
        lo = np.minimum(n * np.abs(d) / s[..., :4].prod(axis=-1), 1.0)
        with np.errstate(divide="ignore"):
            cond = hi / lo
        return np.where(np.isfinite(C).all(axis=-1) & (d != 0), cond, np.inf)


# ---------------------------------------------------------------------- compiled kernels
# One configuration, one loop over the robots: plain Python in the subset numba compiles
# (compiled by :func:`planar_kernels`); the numpy methods above are the reference they are
# tested against. Sums run robot by robot, as numpy's reductions over the robot axis do.


def planar_forward_into(R: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
    """KIN of one configuration ``R`` (shape (3n,)) into ``out``, angles wrapped onto
    (-pi, pi] as :meth:`PlanarCluster.forward` does. Returns whether every value is finite
    (NaN or inf anywhere in ``R`` makes one of them non-finite)."""
    n = R.shape[0] // 3
    sx = 0.0
    sy = 0.0
    for i in range(n):
        sx += R[3 * i]
        sy += R[3 * i + 1]
    cx = sx / n
    cy = sy / n
    vx = R[0] - cx
    vy = R[1] - cy
    thc = math.atan2(vy, vx)
    d = math.hypot(vx, vy)
    ct = math.cos(thc)
    st = math.sin(thc)
    out[0] = cx
    out[1] = cy
    out[2] = wrap_angle_float(thc)
    total = cx + cy + d
    for i in range(n):
        phi = R[3 * i + 2] - thc
        total += phi
        out[3 + i] = wrap_angle_float(phi)
    out[3 + n] = d
    for i in range(1, n - 1):
        rx = R[3 * i] - cx
        ry = R[3 * i + 1] - cy
        u = ct * rx + st * ry
        w = -st * rx + ct * ry
        total += u + w
        out[2 + n + 2 * i] = u
        out[3 + n + 2 * i] = w
    return total - total == 0.0


def planar_inverse_into(C: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
    """INVKIN of one configuration ``C`` (shape (3n,)) into ``out``, headings wrapped onto
    (-pi, pi] as :meth:`PlanarCluster.inverse` does. Returns whether every value is finite."""
    n = C.shape[0] // 3
    cx = C[0]
    cy = C[1]
    thc = C[2]
    d = C[3 + n]
    ct = math.cos(thc)
    st = math.sin(thc)
    # r1 = c + d e(thc); r_i = c + R(thc) (u_i, v_i); robot n keeps the centroid
    x = cx + d * ct
    y = cy + d * st
    out[0] = x
    out[1] = y
    sx = x
    sy = y
    for i in range(1, n - 1):
        k = 2 + n + 2 * i
        u = C[k]
        w = C[k + 1]
        x = cx + ct * u - st * w
        y = cy + st * u + ct * w
        out[3 * i] = x
        out[3 * i + 1] = y
        sx += x
        sy += y
    out[3 * n - 3] = n * cx - sx
    out[3 * n - 2] = n * cy - sy
    total = out[3 * n - 3] + out[3 * n - 2]
    for i in range(n):
        h = thc + C[3 + i]
        total += h
        out[3 * i + 2] = wrap_angle_float(h)
    return total - total == 0.0


def planar_robot_velocity_into(C: NDArray[np.float64], dC: NDArray[np.float64],
                               out: NDArray[np.float64]) -> bool:
    """``J^-1(C) dC`` of one configuration into ``out`` (shapes (3n,)). Returns whether it is
    defined: False for NaN or inf in ``C`` or ``dC`` and at ``d = 0`` (``out`` is then NaN,
    as :meth:`PlanarCluster._robot_velocityn` gives)."""
    n = C.shape[0] // 3
    thc = C[2]
    d = C[3 + n]
    ct = math.cos(thc)
    st = math.sin(thc)
    dcx = dC[0]
    dcy = dC[1]
    dt = dC[2]
    dd = dC[3 + n]
    # r1 = c + d e(thc)
    x = dcx + dd * ct - d * dt * st
    y = dcy + dd * st + d * dt * ct
    out[0] = x
    out[1] = y
    sx = x
    sy = y
    # NaN or inf anywhere makes this sum NaN: every entry of dC reaches the output, and the
    # entries of C that do not (xc, yc, phi) are added in
    total = C[0] + C[1]
    # r_i = c + R(thc) (u, v)
    for i in range(1, n - 1):
        k = 2 + n + 2 * i
        u = C[k]
        w = C[k + 1]
        du = dC[k]
        dw = dC[k + 1]
        x = dcx + ct * du - st * dw + dt * (-st * u - ct * w)
        y = dcy + st * du + ct * dw + dt * (ct * u - st * w)
        out[3 * i] = x
        out[3 * i + 1] = y
        sx += x
        sy += y
    out[3 * n - 3] = n * dcx - sx
    out[3 * n - 2] = n * dcy - sy
    total += out[3 * n - 3] + out[3 * n - 2]
    for i in range(n):
        h = dt + dC[3 + i]
        out[3 * i + 2] = h
        total += h + C[3 + i]
    if d == 0.0:
        # thc (hence every rotated term) is undefined at d = 0: report, do not guess.
        for i in range(3 * n):
            out[i] = math.nan
        return False
    return total - total == 0.0


def planar_condition(C: NDArray[np.float64]) -> float:
    """2-norm condition number of J^-1 at one configuration ``C`` (shape (3n,)), as
    :meth:`PlanarCluster.condition` gives it, in two loops over the robots.

    The 5 x 5 triangular ``T`` of :meth:`PlanarCluster._conditionn` is ``D + t e_5^T`` with
    ``D = diag(1, sqrt(n), sqrt(n-1), 1, 0)``, so ``T T^T = D^2 + t t^T``: a diagonal plus a
    rank-one term, whose extreme eigenvalues :func:`planar_extreme_eigenvalues` finds from
    the secular equation (no SVD, no LAPACK call). ``inf`` at ``d = 0`` and beyond 1/eps; NaN
    for NaN or inf in ``C`` (the public method then raises, naming it).
    """
    n = C.shape[0] // 3
    d = C[3 + n]
    total = C[0] + C[1] + C[2] + d
    for i in range(n):
        total += C[3 + i]
    # p: robot velocities for a unit thc rate, cluster frame: robot 1 (0, d), robot i
    # (-v_i, u_i), robot n keeps the centroid
    px = 0.0
    py = d
    for i in range(1, n - 1):
        k = 2 + n + 2 * i
        px += -C[k + 1]
        py += C[k]
    if total + px + py - (total + px + py) != 0.0:
        return math.nan
    if d == 0.0:
        return math.inf
    lx = -px  # robot n
    ly = -py
    # q = B^T p, as (n-1, 2): row 0 (d, x only), rows i the (u_i, v_i); its sums along x and
    # along y, a = q . e_x and b = q . e_y, follow from robot n's p in closed form
    a = -n * lx
    b = -d - (n - 1) * ly
    ax = a / (n - 1)
    bx = b / (n - 2) if n > 2 else 0.0
    # g^2 = |q_perp|^2, q_perp = q - a/(n-1) e_x - b/(n-2) e_y
    qx = (0.0 - lx) - ax
    g2 = qx * qx
    for i in range(1, n - 1):
        k = 2 + n + 2 * i
        qx = (-C[k + 1] - lx) - ax
        qy = (C[k] - ly) - bx
        g2 += qx * qx + qy * qy
    # the squares of T's last column, at the distinct diagonal entries 0, 1, n-1 and n of D^2
    # (the two 1s take t_0^2 = n and t_3^2 = g^2 together; for n = 2, n-1 = 1 has no weight)
    w0 = d * d * (n / (n - 1))
    w1 = n + g2
    w2 = b * b / ((n - 1) * (n - 2)) if n > 2 else 0.0
    w3 = a * a / (n * (n - 1))
    if not math.isfinite(w0 + w1 + w2 + w3):
        return math.inf  # overflow: beyond working precision
    lam_max, lam_min = planar_extreme_eigenvalues(w0, w1, w2, w3, n)
    hi = max(math.sqrt(lam_max), math.sqrt(n))
    lo = min(math.sqrt(lam_min), 1.0)
    cond = hi / lo
    return cond if cond < _SINGULAR_COND else math.inf


def planar_extreme_eigenvalues(w0: float, w1: float, w2: float, w3: float,
                               n: int) -> tuple[float, float]:
    """Largest and smallest eigenvalue of ``diag(0, 1, n-1, n) + z z^T`` with ``z_j^2 = w_j``
    (``w0, w1 > 0``), each to a few units of rounding, relative.

    Both are roots of the secular equation ``1 + sum_j w_j / (delta_j - lam) = 0``, found by
    Newton's method from a side where it converges monotonically:

    * the largest, above every pole: ``phi(lam) = sum_j w_j / (lam - delta_j) = 1`` with
      ``phi`` decreasing and convex, from a lower bound (``delta + w`` at the top pole with
      weight, and the Rayleigh quotient at ``z``), so every step stays below the root;
    * the smallest, in (0, 1): ``h(lam) = lam (1 + sum_{j>0} w_j / (delta_j - lam)) - w0 =
      0`` with ``h`` increasing and convex, from an upper bound (the root of ``h`` with the
      poles n-1 and n left out), so every step stays above the root. Every term of ``h`` is
      positive, so the root is found to rounding however small it is (near ``d = 0``).
    """
    d2 = n - 1.0
    d3 = float(n)
    total = w0 + w1 + w2 + w3
    top = 1.0
    w_top = w1
    if w2 > 0.0 and d2 > top:
        top, w_top = d2, w2
    if w3 > 0.0:
        top, w_top = d3, w3
    lam = max(top + w_top, (w1 + d2 * w2 + d3 * w3) / total + total)
    for _ in range(200):
        r0 = 1.0 / lam
        r1 = 1.0 / (lam - 1.0)
        r2 = 1.0 / (lam - d2) if w2 > 0.0 else 0.0
        r3 = 1.0 / (lam - d3) if w3 > 0.0 else 0.0
        phi = w0 * r0 + w1 * r1 + w2 * r2 + w3 * r3
        dphi = w0 * r0 * r0 + w1 * r1 * r1 + w2 * r2 * r2 + w3 * r3 * r3
        step = (phi - 1.0) / dphi
        if not step > 0.0:
            break
        lam += step
        if step < 1e-14 * lam:
            break
    lam_max = lam
    s = 1.0 + w1 + w0
    lam = 2.0 * w0 / (s + math.sqrt((s - 2.0 * math.sqrt(w0)) * (s + 2.0 * math.sqrt(w0))))
    for _ in range(200):
        r1 = 1.0 / (1.0 - lam)
        r2 = 1.0 / (d2 - lam) if w2 > 0.0 else 0.0
        r3 = 1.0 / (d3 - lam) if w3 > 0.0 else 0.0
        sig = 1.0 + w1 * r1 + w2 * r2 + w3 * r3
        h = lam * sig - w0
        dh = sig + lam * (w1 * r1 * r1 + w2 * r2 * r2 + w3 * r3 * r3)
        step = h / dh
        if not step > 0.0:
            break
        lam -= step
        if step < 1e-14 * lam:
            break
    return lam_max, lam


_PLANAR_KERNELS: list[Any] = []


def planar_kernels() -> SimpleNamespace | None:
    """The planar kernels compiled by numba (``cache=True``: compiled on a machine's first use,
    loaded from numba's cache afterwards) as ``forward_into``, ``inverse_into``,
    ``robot_velocity_into``,
    ``condition`` and its helper ``extreme_eigenvalues``, or None without numba or with
    ``CLUSTERSPACE_JIT=0``. Built once a process; ``forward_into`` calls the project's one
    angle wrap, :func:`clusterspace.base.wrap_angle_float`, compiled."""
    if not _PLANAR_KERNELS:
        wrap = jit_kernel(wrap_angle_float, error_model="numpy")
        if wrap is None:
            _PLANAR_KERNELS.append(None)
        else:
            eigen = jit_kernel(planar_extreme_eigenvalues, error_model="numpy")
            _PLANAR_KERNELS.append(SimpleNamespace(
                forward_into=jit_kernel(planar_forward_into, error_model="numpy",
                                        replace={"wrap_angle_float": wrap},
                                        variant=code_digest(wrap_angle_float)),
                robot_velocity_into=jit_kernel(planar_robot_velocity_into,
                                               error_model="numpy"),
                inverse_into=jit_kernel(planar_inverse_into, error_model="numpy",
                                        replace={"wrap_angle_float": wrap},
                                        variant=code_digest(wrap_angle_float)),
                condition=jit_kernel(planar_condition, error_model="numpy",
                                     replace={"planar_extreme_eigenvalues": eigen},
                                     variant=code_digest(planar_extreme_eigenvalues)),
                extreme_eigenvalues=eigen,
            ))
    return _PLANAR_KERNELS[0]


# ---------------------------------------------------------------------- one configuration
# The cluster is the fixed model; a OneConfiguration is its data: output buffers allocated
# once, and the compiled kernels above pinned to 1-D contiguous float64 arrays, so a control
# tick costs one compiled call per map, no allocation and no Python-side checks (a call with
# any other input raises TypeError inside numba's dispatcher, and the general path then runs).


def fixed_kernel(dispatcher: Any, *argtypes: Any) -> Any:
    """A copy of the numba kernel ``dispatcher`` compiled (or loaded from numba's cache) for
    ``argtypes`` only: called with other types it raises ``TypeError`` instead of compiling
    another specialization. None if ``dispatcher`` is None (no numba)."""
    if dispatcher is None:
        return None
    import numba

    options = {k: v for k, v in dispatcher.targetoptions.items()
               if k not in ("nopython", "cache")}
    try:
        fixed = numba.njit(cache=True, **options)(dispatcher.py_func)
    except RuntimeError:  # no cache locator or no writable directory, as in jit_kernel
        fixed = numba.njit(**options)(dispatcher.py_func)
    fixed.compile(tuple(argtypes))
    fixed.disable_compile()
    return fixed


def planar_forward_checked(R: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
    """:func:`planar_forward_into` if ``R`` and ``out`` have one size, 3n with n >= 2 (else
    False): the sizes, checked inside the compiled call."""
    size = out.shape[0]
    if R.shape[0] != size or size < 6 or size % 3 != 0:
        return False
    return planar_forward_into(R, out)


def planar_inverse_checked(C: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
    """:func:`planar_inverse_into` if ``C`` and ``out`` have one size, 3n with n >= 2."""
    size = out.shape[0]
    if C.shape[0] != size or size < 6 or size % 3 != 0:
        return False
    return planar_inverse_into(C, out)


def planar_robot_velocity_checked(C: NDArray[np.float64], dC: NDArray[np.float64],
                                  out: NDArray[np.float64]) -> bool:
    """:func:`planar_robot_velocity_into` if ``C``, ``dC`` and ``out`` have one size, 3n
    with n >= 2."""
    size = out.shape[0]
    if C.shape[0] != size or dC.shape[0] != size or size < 6 or size % 3 != 0:
        return False
    return planar_robot_velocity_into(C, dC, out)


def planar_forward_robot_velocity_checked(R: NDArray[np.float64], dC: NDArray[np.float64],
                                          C: NDArray[np.float64],
                                          dR: NDArray[np.float64]) -> bool:
    """KIN of ``R`` into ``C``, then ``J^-1(C) dC`` into ``dR``: the two maps of a tick in one
    compiled call (the same kernels, so the values of the two calls bit for bit). False if
    the sizes differ or either map reports a problem."""
    if not planar_forward_checked(R, C):
        return False
    return planar_robot_velocity_checked(C, dC, dR)


class OneConfiguration:
    """KIN, INVKIN and ``J^-1 dC`` of one configuration of a cluster, one compiled call each,
    into buffers allocated once (the cluster is the model, this object its data).

    Built by :meth:`PlanarCluster.one_configuration` and
    :meth:`~clusterspace.kinematics.composite.CompositeCluster.one_configuration`. The
    kernels are the cluster's own compiled one-configuration kernels (the ones its
    ``forward`` and the like call for a 1-D array), so the values are those of the cluster's
    methods; only the Python around the call is gone. Input that the kernels do not take (not
    a 1-D contiguous float64 array of the cluster's size, NaN or inf, a singular
    configuration) or a cluster without kernels (no numba, the compass convention) takes the
    cluster's general method, which raises naming the problem.

    Each method writes its result into ``out`` if given, else into this object's buffer
    (:attr:`C`, :attr:`R` or :attr:`dR`) and returns it: the next call overwrites it, so copy
    a result to keep it.

    Parameters
    ----------
    cluster : Cluster
        The model.
    forward, inverse, robot_velocity : numba kernel or None
        ``forward(R, out, *extra)``, ``inverse(C, out, *extra)`` and
        ``robot_velocity(C, dC, out, *extra)``, each returning whether the result is valid.
    extra : tuple
        Further arguments of every kernel (a composite's model and work arrays).
    forward_robot_velocity : numba kernel or None
        ``forward_robot_velocity(R, dC, C, dR, *extra)``: KIN, then J^-1 dC at the
        configuration found, in one call (:meth:`forward_robot_velocity`); None: the two
        kernels one after the other.

    Attributes
    ----------
    cluster : Cluster
    C, R, dR : ndarray, shape (N,)
        The default outputs of :meth:`forward`, :meth:`inverse` and :meth:`robot_velocity`.

    Examples
    --------
    >>> import numpy as np
    >>> cl = PlanarCluster(3)
    >>> kin = cl.one_configuration()
    >>> R = np.array([1.0, 0, 0, -1, 1, 0, -1, -1, 0])
    >>> bool(np.allclose(kin.forward(R), cl.forward(R)))
    True
    >>> dR = kin.robot_velocity(kin.C, np.ones(9))
    >>> bool(np.allclose(dR, cl.robot_velocity(cl.forward(R), np.ones(9))))
    True
    """

    __slots__ = ("C", "R", "_extra", "_forward", "_forward_robot_velocity", "_inverse",
                 "_robot_velocity", "cluster", "dR")

    def __init__(self, cluster: Cluster, forward: Any, inverse: Any, robot_velocity: Any,
                 extra: tuple[Any, ...] = (), forward_robot_velocity: Any = None) -> None:
        self.cluster = cluster
        self.C = np.empty(cluster.size)
        self.R = np.empty(cluster.size)
        self.dR = np.empty(cluster.size)
        off = cluster._conv is not None
        self._forward = None if off else forward
        self._inverse = None if off else inverse
        self._robot_velocity = None if off else robot_velocity
        self._forward_robot_velocity = None if off else forward_robot_velocity
        self._extra = tuple(extra)

    @property
    def backend(self) -> str:
        """``"numba"`` if the calls take the compiled kernels, else ``"numpy"``."""
        return "numpy" if self._forward is None else "numba"

    def forward(self, R: NDArray[np.float64],
                out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """KIN of one configuration ``R`` (shape (N,)) into ``out`` (default :attr:`C`)."""
        if out is None:
            out = self.C
        elif np.shape(out) != self.C.shape:
            raise ValueError(f"out: expected an array of shape {self.C.shape}, got "
                             f"{np.shape(out)}")
        try:
            if self._forward(R, out, *self._extra):
                return out
        except TypeError:  # not the kernels' input (or no kernels): the general path
            pass
        out[...] = self.cluster.forward(R)
        return out

    def inverse(self, C: NDArray[np.float64],
                out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """INVKIN of one configuration ``C`` into ``out`` (default :attr:`R`)."""
        if out is None:
            out = self.R
        elif np.shape(out) != self.R.shape:
            raise ValueError(f"out: expected an array of shape {self.R.shape}, got "
                             f"{np.shape(out)}")
        try:
            if self._inverse(C, out, *self._extra):
                return out
        except TypeError:
            pass
        out[...] = self.cluster.inverse(C)
        return out

    def robot_velocity(self, C: NDArray[np.float64], dC: NDArray[np.float64],
                       out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """``J^-1(C) dC`` of one configuration into ``out`` (default :attr:`dR`)."""
        if out is None:
            out = self.dR
        elif np.shape(out) != self.dR.shape:
            raise ValueError(f"out: expected an array of shape {self.dR.shape}, got "
                             f"{np.shape(out)}")
        try:
            if self._robot_velocity(C, dC, out, *self._extra):
                return out
        except TypeError:
            pass
        out[...] = self.cluster.robot_velocity(C, dC)
        return out

    def forward_robot_velocity(
            self, R: NDArray[np.float64], dC: NDArray[np.float64],
            out: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``C = KIN(R)`` and ``dR = J^-1(C) dC`` in one compiled call: :meth:`forward` then
        :meth:`robot_velocity` at the configuration just found, with the same values (the
        same kernels, one dispatch instead of two).

        For a tick whose cluster-rate command ``dC`` is known before this tick's ``C`` (a
        feed-forward rate, a command computed from the previous measurement); a law that needs
        this tick's ``C`` first calls :meth:`forward`, then :meth:`robot_velocity`.

        Parameters
        ----------
        R, dC : ndarray, shape (N,)
            Robot configuration and cluster rates.
        out : (ndarray, ndarray), optional
            Where ``C`` and ``dR`` go (default :attr:`C` and :attr:`dR`).

        Returns
        -------
        C, dR : ndarray, shape (N,)
        """
        if out is None:
            C, dR = self.C, self.dR
        else:
            try:
                C, dR = out
            except (TypeError, ValueError):
                raise ValueError(f"out: expected two arrays (C, dR) of shape {self.C.shape}, "
                                 f"got {type(out).__name__}") from None
            if np.shape(C) != self.C.shape or np.shape(dR) != self.dR.shape:
                raise ValueError(f"out: expected two arrays of shape {self.C.shape}, got "
                                 f"{np.shape(C)} and {np.shape(dR)}")
        k = self._forward_robot_velocity
        try:
            if k(R, dC, C, dR, *self._extra):
                return C, dR
        except TypeError:  # not the kernels' input (or no kernels): the general path
            pass
        C[...] = self.cluster.forward(R)
        dR[...] = self.cluster.robot_velocity(C, dC)
        return C, dR


_PLANAR_FIXED: list[Any] = []


def planar_fixed_kernels() -> SimpleNamespace | None:
    """:func:`planar_kernels`' ``forward_into``, ``inverse_into`` and
    ``robot_velocity_into`` behind a size check (:func:`planar_forward_checked` and the
    like), pinned to 1-D contiguous float64 arrays (:func:`fixed_kernel`), for
    :class:`OneConfiguration`; None without numba. Built once a process."""
    if not _PLANAR_FIXED:
        pk = planar_kernels()
        if pk is None:
            _PLANAR_FIXED.append(None)
        else:
            import numba

            a = numba.float64[::1]
            fwd = jit_kernel(planar_forward_checked, error_model="numpy",
                             replace={"planar_forward_into": pk.forward_into},
                             variant=code_digest(wrap_angle_float))
            inv = jit_kernel(planar_inverse_checked, error_model="numpy",
                             replace={"planar_inverse_into": pk.inverse_into},
                             variant=code_digest(wrap_angle_float))
            rv = jit_kernel(planar_robot_velocity_checked, error_model="numpy",
                            replace={"planar_robot_velocity_into": pk.robot_velocity_into})
            both = jit_kernel(planar_forward_robot_velocity_checked, error_model="numpy",
                              replace={"planar_forward_checked": fwd,
                                       "planar_robot_velocity_checked": rv},
                              variant=code_digest(wrap_angle_float))
            _PLANAR_FIXED.append(SimpleNamespace(
                forward_into=fixed_kernel(fwd, a, a),
                inverse_into=fixed_kernel(inv, a, a),
                robot_velocity_into=fixed_kernel(rv, a, a, a),
                forward_robot_velocity_into=fixed_kernel(both, a, a, a, a),
            ))
    return _PLANAR_FIXED[0]
