"""Cluster-space dynamics: ``d/dt J^-1`` and the cluster-space model of Mas & Kitts (2014).

With robot-space dynamics ``M_r(R) R_ddot + V_r(R, R_dot) + G_r = F_r`` and the cluster's
``R = INVKIN(C)``, ``R_dot = J^-1(C) C_dot``, ``R_ddot = J^-1 C_ddot + (d/dt J^-1) C_dot``;
multiplying by ``J^-T`` gives the cluster-space model::

    M_c C_ddot + V_c + G_c = F_c,   M_c = J^-T M_r J^-1,
    V_c = J^-T (M_r (d/dt J^-1) C_dot + V_r),   G_c = J^-T G_r,   F_r = J^T F_c

(:func:`cluster_space_terms`). ``d/dt J^-1 = sum_k (dJ^-1/dc_k) dc_k`` is the one new
kinematic quantity; :func:`inverse_jacobian_rate` gives it for any cluster:

- the built-ins defined in sympy (``line2``, ``triangle3``, ..., and the 4-DOF
  ``line2_4dof`` and ``triangle3_4dof``): generated symbolically from
  the inverse kinematics, like their Jacobians, and stored in ``_generated/rates/`` so that
  using them needs numpy only (``python -m clusterspace.kinematics.cluster_dynamics --write``
  regenerates; the tests check stored against fresh);
- ``planar(n)``: written out per robot, O(n) for the vector ``(d/dt J^-1) C_dot``;
- user clusters: :func:`define_inverse_jacobian_rate` with the same arguments as
  ``define_cluster`` generates the kernels at run time (cached per definition); a
  definition without a closed-form inverse gets ``d/dt J^-1 = -J^-1 (d/dt J) J^-1`` with
  ``d/dt J`` generated from the forward kinematics;
- a relabelled cluster: its base's, permuted.

Both kernels are ENU only (a compass-convention cluster raises); every function takes leading
batch dimensions.

Examples
--------
>>> import numpy as np
>>> from clusterspace.kinematics import cluster
>>> cl = cluster("line2")
>>> rate = inverse_jacobian_rate(cl)
>>> C, dC = np.array([0, 0, 0.3, 0, 0, 2.0]), np.array([0, 0, 0.5, 0, 0, 0])
>>> a = rate.bias(C, dC)               # (d/dt J^-1) dC: centripetal acceleration of the ends
>>> bool(np.isclose(np.hypot(a[0], a[1]), 2.0 * 0.5**2))
True
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.kinematics.cluster import Cluster, RelabelledCluster
from clusterspace.kinematics.planar import PlanarCluster

__all__ = [
    "RATE_BUILTINS",
    "RATE_BUILTINS_SLOW",
    "InverseJacobianRate",
    "cluster_space_terms",
    "define_inverse_jacobian_rate",
    "generate_rate_source",
    "inverse_jacobian_rate",
    "planar_acceleration_bias",
]

#: Built-ins whose ``d/dt J^-1`` kernels are stored in ``_generated/rates/`` (the test suite
#: regenerates these and compares).
RATE_BUILTINS = ("line2", "line3", "triangle3", "triangle3_skew", "cross4", "line2_4dof")
#: Stored too, but minutes to regenerate with sympy (``--write`` and the check of
#: :func:`main` cover them; the tests check them against finite differences instead).
RATE_BUILTINS_SLOW = ("triangle3_4dof",)
_STORED = Path(__file__).with_name("_generated") / "rates"


# ---------------------------------------------------------------------------- the model
def cluster_space_terms(
    Jinv: ArrayLike, bias: ArrayLike, M_r: ArrayLike, V_r: ArrayLike, G_r: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``M_c``, ``V_c``, ``G_c`` from the robot-space terms and the cluster's ``J^-1``.

    Parameters
    ----------
    Jinv : array, (..., N, N)
        ``J^-1(C)``.
    bias : array, (..., N)
        ``(d/dt J^-1) C_dot`` (:meth:`InverseJacobianRate.bias`).
    M_r : array, (..., N, N)
        Robot-space mass matrix (block diagonal for independent robots).
    V_r, G_r : array, (..., N)
        Robot-space Coriolis/damping and disturbance terms.

    Returns
    -------
    M_c : (..., N, N) symmetric positive definite where ``J^-1`` has full rank.
    V_c, G_c : (..., N)
    """
    Jinv = np.asarray(Jinv, dtype=float)
    JiT = np.swapaxes(Jinv, -1, -2)
    M_r = np.asarray(M_r, dtype=float)
    M_c = JiT @ M_r @ Jinv
    M_c = 0.5 * (M_c + np.swapaxes(M_c, -1, -2))  # exact symmetry despite rounding
    inner = (M_r @ np.asarray(bias, dtype=float)[..., None])[..., 0] + np.asarray(V_r, float)
    V_c = (JiT @ inner[..., None])[..., 0]
    G_c = (JiT @ np.asarray(G_r, dtype=float)[..., None])[..., 0]
    return M_c, V_c, G_c


# ---------------------------------------------------------------------------- the rate
class InverseJacobianRate:
    """``d/dt J^-1`` of one cluster: :meth:`bias` ``(d/dt J^-1) C_dot`` and :meth:`rate`
    (the matrix). Build with :func:`inverse_jacobian_rate` or
    :func:`define_inverse_jacobian_rate`.

    Attributes
    ----------
    cluster : Cluster
        The cluster it belongs to.
    source : str
        Where the kernels come from: ``"stored"``, ``"generated"``, ``"forward"`` (from
        ``d/dt J``), ``"planar"`` or ``"relabelled"``.

    Parameters
    ----------
    cluster, source
        As the attributes.
    rate_n, bias_n : callable, optional
        Generated batched kernels ``(C, dC) -> d/dt J^-1`` and ``-> (d/dt J^-1) dC``.
    jacobian_rate_n : callable, optional
        Generated ``(R, dR) -> d/dt J`` (definitions without a closed-form inverse).
    base : InverseJacobianRate, optional
        The base cluster's rate (relabelled clusters).
    """

    def __init__(self, cluster: Cluster, source: str, *,
                 rate_n: Callable | None = None, bias_n: Callable | None = None,
                 jacobian_rate_n: Callable | None = None,
                 base: InverseJacobianRate | None = None) -> None:
        self.cluster = cluster
        self.source = source
        self._rate_n, self._bias_n = rate_n, bias_n
        self._jacobian_rate_n = jacobian_rate_n
        self._base = base

    def _inputs(self, C: ArrayLike, dC: ArrayLike) -> tuple[NDArray, NDArray]:
        N = self.cluster.size
        C = np.asarray(C, dtype=float)
        dC = np.asarray(dC, dtype=float)
        if C.shape[-1:] != (N,) or dC.shape[-1:] != (N,):
            raise ValueError(f"{self.cluster.name}: C and dC: expected last dimension {N}, "
                             f"got {C.shape} and {dC.shape}")
        if not (np.isfinite(C).all() and np.isfinite(dC).all()):
            raise ValueError(f"{self.cluster.name}: C and dC: expected finite values")
        C, dC = np.broadcast_arrays(C, dC)
        return C, dC

    def bias(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """``(d/dt J^-1)(C, C_dot) C_dot``: the robots' acceleration at zero ``C_ddot``,
        shape (..., N)."""
        C, dC = self._inputs(C, dC)
        if self.source == "planar":
            return planar_acceleration_bias(self.cluster.n, C, dC)  # type: ignore[arg-type]
        if self.source == "relabelled":
            cl: RelabelledCluster = self.cluster  # type: ignore[assignment]
            return cl._from_base(self._base.bias(C, dC))  # type: ignore[union-attr]
        if self._bias_n is not None:
            return np.asarray(self._bias_n(C, dC), dtype=float)
        return (self.rate(C, dC) @ dC[..., None])[..., 0]

    def rate(self, C: ArrayLike, dC: ArrayLike) -> NDArray[np.float64]:
        """``d/dt J^-1 = sum_k (dJ^-1/dc_k) dc_k``, shape (..., N, N)."""
        C, dC = self._inputs(C, dC)
        if self._rate_n is not None:
            return np.asarray(self._rate_n(C, dC), dtype=float)
        if self._jacobian_rate_n is not None:
            cl = self.cluster
            R = cl.inverse(C)
            Jinv = cl.inverse_jacobian(C)
            dR = (Jinv @ dC[..., None])[..., 0]
            Jdot = np.asarray(self._jacobian_rate_n(R, dR), dtype=float)
            return -Jinv @ Jdot @ Jinv
        if self.source == "relabelled":
            cl_r: RelabelledCluster = self.cluster  # type: ignore[assignment]
            return self._base.rate(C, dC)[..., cl_r._inv, :]  # type: ignore[union-attr]
        # planar: the quadratic form Q(x) = H[x, x] of the bias, polarised column by column:
        # H[dC, e_j] = (Q(dC + e_j) - Q(dC - e_j)) / 4, exact for a quadratic form.
        N = self.cluster.size
        eye = np.eye(N)
        Cb = np.broadcast_to(C[..., None, :], C.shape[:-1] + (N, N))
        plus = self.bias(Cb, dC[..., None, :] + eye)
        minus = self.bias(Cb, dC[..., None, :] - eye)
        return np.swapaxes((plus - minus) / 4.0, -1, -2)

    def __repr__(self) -> str:
        return f"InverseJacobianRate({self.cluster.name!r}, source={self.source!r})"


def planar_acceleration_bias(n: int, C: NDArray[np.float64], dC: NDArray[np.float64]
                             ) -> NDArray[np.float64]:
    """``(d/dt J^-1) C_dot`` of ``planar(n)``, O(n): the second derivative of INVKIN along
    ``C_dot`` (``r_1 = c + d e(thc)``, ``r_i = c + R(thc)(u_i, v_i)``, ``r_n`` from the
    centroid, headings linear in ``C``).

    Parameters
    ----------
    n : int
        Number of robots.
    C, dC : ndarray, (..., 3n)
        Cluster pose and velocity.
    """
    c_th = C[..., 2]
    d = C[..., 3 + n]
    uv = C[..., 4 + n:].reshape(C.shape[:-1] + (n - 2, 2))
    w = dC[..., 2]
    dd = dC[..., 3 + n]
    duv = dC[..., 4 + n:].reshape(dC.shape[:-1] + (n - 2, 2))
    ct, st = np.cos(c_th), np.sin(c_th)
    a = np.zeros(C.shape[:-1] + (n, 2))
    # r1'' (quadratic part) = 2 dd w e'(thc) + d w^2 e''(thc)
    a[..., 0, 0] = -2 * dd * w * st - d * w**2 * ct
    a[..., 0, 1] = 2 * dd * w * ct - d * w**2 * st
    # r_i'' = 2 w R'(thc) (du, dv) - w^2 R(thc) (u, v)
    ctb, stb, wb = ct[..., None], st[..., None], w[..., None]
    u, v = uv[..., 0], uv[..., 1]
    du, dv = duv[..., 0], duv[..., 1]
    a[..., 1:n - 1, 0] = 2 * wb * (-stb * du - ctb * dv) - wb**2 * (ctb * u - stb * v)
    a[..., 1:n - 1, 1] = 2 * wb * (ctb * du - stb * dv) - wb**2 * (stb * u + ctb * v)
    a[..., n - 1, :] = -a[..., : n - 1, :].sum(axis=-2)
    out = np.zeros(C.shape)
    P = out.reshape(C.shape[:-1] + (n, 3))
    P[..., :2] = a
    return out


# ---------------------------------------------------------------------------- generation
def generate_rate_source(name: str, robot_syms: Sequence[Any], cluster_syms: Sequence[Any],
                         forward: Sequence[Any], inverse: Sequence[Any] | None) -> str:
    """The numeric source of a cluster's ``d/dt J^-1`` kernels (sympy; no compilation).

    With an inverse: ``inverse_jacobian_rate{1,n}(C, dC)`` (the matrix) and
    ``robot_acceleration_bias{1,n}(C, dC)`` (the matrix times ``dC``), from the Hessian of
    INVKIN. Without one: ``jacobian_rate{1,n}(R, dR)`` (``d/dt J``) from the forward
    kinematics. The code is emitted by the same printer as the cluster's own kernels.

    Parameters
    ----------
    name : str
        Cluster name (for the header).
    robot_syms, cluster_syms : sequence of sympy.Symbol
        The robot and cluster variables, in vector order.
    forward : sequence of sympy expressions
        KIN (used without an inverse).
    inverse : sequence of sympy expressions or None
        INVKIN in the cluster symbols.
    """
    import sympy as sp

    from clusterspace.kinematics.symbolic import _emit

    N = len(robot_syms)
    lines = [
        f"# Generated by clusterspace.kinematics.cluster_dynamics for cluster {name!r}. "
        "Do not edit.",
        "# Regenerate with: python -m clusterspace.kinematics.cluster_dynamics --write",
        "from math import *  # noqa: F403 (the scalar kernels call math functions by name)",
        "",
        "import numpy",
        "",
        f"SIZE = {N}",
        "",
    ]
    if inverse is not None:
        cs_ = sp.symbols(f"c0:{N}")
        dcs = sp.symbols(f"dc0:{N}")
        to_c = dict(zip(cluster_syms, cs_, strict=True))
        inv = sp.Matrix([sp.sympify(e).xreplace(to_c) for e in inverse])
        Ji = inv.jacobian(sp.Matrix(cs_))
        rate = sp.zeros(N, N)
        for k in range(N):
            rate += Ji.diff(cs_[k]) * dcs[k]
        bias = rate * sp.Matrix(dcs)
        args = [("C", cs_), ("dC", dcs)]
        lines += _emit("inverse_jacobian_rate", args, list(rate), N, True)
        lines += _emit("robot_acceleration_bias", args, list(bias), N, False)
    else:
        rs = sp.symbols(f"r0:{N}")
        drs = sp.symbols(f"dr0:{N}")
        to_r = dict(zip(robot_syms, rs, strict=True))
        fwd = sp.Matrix([sp.sympify(e).xreplace(to_r) for e in forward])
        J = fwd.jacobian(sp.Matrix(rs))
        rate = sp.zeros(N, N)
        for k in range(N):
            rate += J.diff(rs[k]) * drs[k]
        lines += _emit("jacobian_rate", [("R", rs), ("dR", drs)], list(rate), N, True)
    return "\n".join(lines).rstrip() + "\n"


def _definition_source(name: str, robot_vars: Sequence[Any], cluster_vars: Sequence[Any],
                       inverse: Mapping[Any, Any] | Sequence[Any] | None, m: int, p: int,
                       r: int) -> str:
    import sympy as sp

    from clusterspace.kinematics.symbolic import analyse_definition

    spec, robot_syms, fwd, inv = analyse_definition(name, robot_vars, cluster_vars, inverse,
                                                    m, p, r)
    cluster_syms = [sp.Symbol(v.name) for v in spec.cluster]
    return generate_rate_source(name, robot_syms, cluster_syms, fwd, inv)


def builtin_rate_source(name: str) -> str:
    """Generate (with sympy) the ``d/dt J^-1`` source of a built-in, as stored."""
    from clusterspace.kinematics.builtins import BUILTINS

    b = BUILTINS[name]
    args = b.define_args()
    return _definition_source(args["name"], args["robot_vars"], args["cluster_vars"],
                              args["inverse"], b.m, b.p, b.r)


def stored_rate_source(name: str) -> str:
    """The stored ``d/dt J^-1`` source of a built-in."""
    return (_STORED / f"{name}.py").read_text()


def _kernels(namespace: Mapping[str, Any]) -> dict[str, Callable]:
    if "inverse_jacobian_raten" in namespace:
        return dict(rate_n=namespace["inverse_jacobian_raten"],
                    bias_n=namespace["robot_acceleration_biasn"])
    return dict(jacobian_rate_n=namespace["jacobian_raten"])


_RUNTIME: dict[str, dict[str, Callable]] = {}


def define_inverse_jacobian_rate(
    cluster: Cluster,
    robot_vars: Sequence[Any],
    cluster_vars: Sequence[Any],
    inverse: Mapping[Any, Any] | Sequence[Any] | None = None,
    *,
    m: int = 3,
    p: int = 2,
    r: int = 1,
) -> InverseJacobianRate:
    """``d/dt J^-1`` of a user cluster, generated from its sympy definition.

    Parameters
    ----------
    cluster : Cluster
        The cluster ``define_cluster`` returned for this definition.
    robot_vars, cluster_vars, inverse, m, p, r
        The same arguments given to ``define_cluster``.

    Returns
    -------
    InverseJacobianRate
        Kernels compiled once per definition (cached for the process).
    """
    from clusterspace.kinematics.symbolic import compile_source

    _check_enu(cluster)
    src = _definition_source(cluster.name, robot_vars, cluster_vars, inverse, m, p, r)
    if src not in _RUNTIME:
        _RUNTIME[src] = _kernels(compile_source(src, cluster.name + " rates"))
    kern = _RUNTIME[src]
    return InverseJacobianRate(cluster, "generated" if "rate_n" in kern else "forward", **kern)


def _check_enu(cluster: Cluster) -> None:
    if cluster.convention != "enu":
        raise ValueError(f"{cluster.name}: d/dt J^-1 is defined in the ENU convention; got a "
                         f"cluster in {cluster.convention!r} (use cluster.with_convention('enu'))")


def inverse_jacobian_rate(cluster: Cluster) -> InverseJacobianRate:
    """``d/dt J^-1`` of a built-in, ``planar(n)`` or relabelled cluster.

    Raises
    ------
    ValueError
        For a compass-convention cluster, or a user cluster (use
        :func:`define_inverse_jacobian_rate` with its definition).
    """
    _check_enu(cluster)
    if isinstance(cluster, PlanarCluster):
        return InverseJacobianRate(cluster, "planar")
    if isinstance(cluster, RelabelledCluster):
        return InverseJacobianRate(cluster, "relabelled",
                                   base=inverse_jacobian_rate(cluster.base))
    module = getattr(getattr(cluster, "_forwardn", None), "__module__", "") or ""
    stored = RATE_BUILTINS + RATE_BUILTINS_SLOW
    if cluster.name in stored and module.endswith(f"_generated.{cluster.name}"):
        mod = importlib.import_module(f"clusterspace.kinematics._generated.rates.{cluster.name}")
        return InverseJacobianRate(cluster, "stored", **_kernels(vars(mod)))
    raise ValueError(
        f"{cluster.name}: no stored d/dt J^-1; for a user cluster call "
        "define_inverse_jacobian_rate(cluster, robot_vars, cluster_vars, inverse) with the "
        "arguments given to define_cluster"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Regenerate or check the stored d/dt J^-1.")
    parser.add_argument("--write", action="store_true", help="write _generated/rates/*.py")
    args = parser.parse_args(argv)
    stale = []
    for name in RATE_BUILTINS + RATE_BUILTINS_SLOW:
        src = builtin_rate_source(name)
        path = _STORED / f"{name}.py"
        if args.write:
            path.parent.mkdir(exist_ok=True)
            init = path.parent / "__init__.py"
            if not init.exists():
                init.write_text('"""Generated d/dt J^-1 kernels of the built-ins. Do not edit '
                                'by hand."""\n')
            path.write_text(src)
            print(f"wrote {path}")
        elif not path.exists() or path.read_text() != src:
            stale.append(name)
    if stale:
        print("stale generated rate kernels: " + ", ".join(stale))
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
