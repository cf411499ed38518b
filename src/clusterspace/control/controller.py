"""The cluster-space controller: law, inverse Jacobian, guards and limits (paper Fig. 2).

One servo tick of :class:`ClusterController` does, in order:

1. **Input check.** ``C_hat``, ``C_des`` and ``dC_des`` must have shape ``(N,)``. If any value
   of ``C_hat`` or ``C_des`` is NaN or inf (an estimator that has lost its inputs, a robot not
   yet seen), the command is zero velocity and ``info.reason == "no input"``.
2. **Error.** ``e = C_des - C_hat``; angle variables (``cluster.angle_mask``) are wrapped to
   (-pi, pi] (:func:`clusterspace.base.wrap_angle`), so a setpoint of 179 deg reached from
   -179 deg is a 2 deg error, not 358 deg.
3. **Law.** Per variable ``j``::

       u_j = ff * dC_des_j + kp_j e_j + ki_j I_j + kd_j de_j/dt

   ``ff`` is 1 when ``feedforward=True``. Variables that appear in none of the gain
   dictionaries (or in ``uncontrolled``) are *uncontrolled*: ``u_j = 0`` (no feed-forward
   either), so the robots do not act on them (the paper's Fig. 6 leaves the relative
   orientations free). The derivative is taken on the (wrapped) error and low-pass filtered
   with time constant ``Gains.d_filter_s`` because differentiating GPS noise is useless.
4. **Extra terms** (``extra_terms=``): cluster-space terms (for example potential-field
   avoidance) are added to ``u`` here.
5. **Cluster-space saturation.** ``|u_j| <= CommandLimits.cluster_rate[name]`` per variable
   (a rate limit on that variable: m/s or rad/s).
6. **Inverse Jacobian.** ``dR = J^-1(C_hat) u`` through the inverse strategy (``inverse=``;
   ``"exact"`` is the analytic J^-1; clusterspace.control.singularity registers ``"dls"`` with
   :func:`register_inverse`). With ``jacobian_every=k`` J^-1 and its condition number are
   re-evaluated every ``k`` ticks and held in between (the paper's dual-rate idea, Sec. VIII-C).
   The strategy returns an operator: ``"exact"`` forms the matrix only for small clusters; for
   a large one it applies ``cluster.robot_velocity(C_held, u)`` (:class:`InverseJacobianAt`),
   O(n) for the ``planar`` cluster.
7. **Singularity guard** (Sec. VIII-B, "computational amplification"). The 2-norm condition
   number ``kappa`` of J^-1 is monitored. Above ``condition_limit`` the command is scaled by
   ``condition_limit / kappa`` (it fades out as the cluster nears the singular set) unless the
   inverse strategy bounds its own gains (``strategy.bounded``, as ``"dls"``); at a
   singular configuration (J^-1 undefined) the command is zero. ``info.guard_active`` says so.
8. **Robot-space extra terms** are added to ``dR``.
9. **Robot saturation.** Every robot's translational speed ``sqrt(xdot^2 + ydot^2)`` is kept
   under ``CommandLimits.robot_speed`` (default 1 m/s, as in the paper) and, optionally, its
   turn rate under ``robot_turn_rate``. The *whole* command vector is scaled by one factor, so
   the direction of motion in cluster space is kept (the cluster slows down, it does not
   distort).
10. **Anti-windup.** The integrator does not integrate a variable whose command was saturated
    (by 5, 7 or 9) in the direction of its error (conditional integration), and ``|ki I|`` is
    bounded by ``Gains.i_limit``.

The result is never NaN or inf: a last check replaces a non-finite command by zero.

The steps are written once, as functions over numpy arrays (:func:`cluster_law`,
:func:`cluster_rate_limit`, :func:`singularity_guard`, :func:`robot_limits_and_windup`); with
numba installed the controller runs the same functions compiled (:func:`law_kernels`). For a
small cluster with a generated closed-form J^-1 (every built-in but ``planar``, and clusters
from :func:`~clusterspace.kinematics.symbolic.define_cluster` with an inverse), the
``"exact"`` strategy and no extra terms, the whole tick is one compiled call
(:func:`control_tick`, ``ClusterController.fused``): the same kernels composed with the
cluster's generated J^-1 kernel and :func:`jacobi_condition` (the condition number by Jacobi
rotations; numpy's SVD, :func:`condition_number`, is its reference). The numpy functions are
the reference the tests hold the compiled ones to.

The controller is an object with explicit state (python-control / Drake style): it holds only
its configuration; everything that changes from tick to tick is in :class:`ControllerState`,
passed in and returned by :meth:`ClusterController.step`.
"""

from __future__ import annotations

import functools
import math
import os
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from types import SimpleNamespace
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import FLOAT64 as _F64
from clusterspace.base import (
    SingularConfigurationError,
    kernel_digest,
    wrap_angle_array,
    wrap_angle_float,
)
from clusterspace.base import is_float64 as _f64
from clusterspace.kinematics.cluster import Cluster, code_digest, jit_kernel

__all__ = [
    "BACKENDS",
    "INVERSE_STRATEGIES",
    "LAW_KERNELS",
    "LAW_ROWS",
    "REASONS",
    "ClusterController",
    "CommandLimits",
    "ControllerState",
    "ExactInverse",
    "ExtraTerm",
    "Gains",
    "InverseJacobianAt",
    "InverseStrategy",
    "StepInfo",
    "TermContext",
    "cluster_law",
    "cluster_rate_limit",
    "cluster_term",
    "compiled_condition",
    "compiled_tick",
    "condition_number",
    "control_tick",
    "heading_reduced_condition",
    "heading_structure",
    "jacobi_column_extremes",
    "jacobi_condition",
    "jacobi_extreme_singular_values",
    "law_kernels",
    "register_inverse",
    "robot_limits_and_windup",
    "robot_term",
    "select",
    "select_loop",
    "singularity_guard",
    "wrap_selected",
    "wrap_selected_loop",
]





def _per_variable(
    cluster: Cluster, values: Mapping[str, float] | float | None, what: str, default: float
) -> NDArray[np.float64]:
    """Resolve a {name: value} mapping (or one value for all) to a cluster-ordered array."""
    out = np.full(getattr(cluster, "cluster_size", cluster.size), default, dtype=float)
    if values is None:
        return out
    if isinstance(values, int | float):
        out[:] = float(values)
        return out
    if not isinstance(values, Mapping):
        raise ValueError(f"{what}: expected a mapping of cluster variable names to numbers")
    return cluster.vector(values, out, what)


@dataclass(frozen=True)
class Gains:
    """Per-variable gains of the cluster-space PID law.

    Parameters
    ----------
    kp, kd, ki : mapping of str to float
        Proportional (1/s), derivative (dimensionless) and integral (1/s^2) gains, keyed by
        cluster variable name (``cluster.cluster_vars``). A variable in none of the three is
        uncontrolled. Gains must be finite and non-negative.
    i_limit : float or mapping of str to float, optional
        Bound on the integral contribution ``|ki_j I_j|`` (same unit as the command, m/s or
        rad/s). Default: unbounded (the conditional-integration anti-windup still applies).
    d_filter_s : float
        Time constant (s) of the first-order low-pass filter on the error derivative.
        ``0`` means no filtering.

    Examples
    --------
    >>> import clusterspace as cs
    >>> g = Gains(kp={"xc": 0.5, "yc": 0.5, "d": 0.8}, kd={"d": 0.1})
    >>> g.controlled(cs.cluster("line2"))
    ('xc', 'yc', 'd')
    """

    kp: Mapping[str, float] = field(default_factory=dict)
    kd: Mapping[str, float] = field(default_factory=dict)
    ki: Mapping[str, float] = field(default_factory=dict)
    i_limit: Mapping[str, float] | float | None = None
    d_filter_s: float = 0.0

    @classmethod
    def uniform(
        cls,
        names: Iterable[str],
        kp: float = 0.0,
        kd: float = 0.0,
        ki: float = 0.0,
        **kwargs: Any,
    ) -> Gains:
        """The same gains on every named variable (zero gains are left out).

        Examples
        --------
        >>> g = Gains.uniform(("xc", "yc"), kp=0.5, kd=0.1)
        >>> dict(g.kp), dict(g.kd), dict(g.ki)
        ({'xc': 0.5, 'yc': 0.5}, {'xc': 0.1, 'yc': 0.1}, {})
        """
        names = tuple(names)
        if not any((kp, kd, ki)):
            raise ValueError("gains: at least one of kp, kd, ki must be non-zero")
        return cls(
            kp={nm: kp for nm in names} if kp else {},
            kd={nm: kd for nm in names} if kd else {},
            ki={nm: ki for nm in names} if ki else {},
            **kwargs,
        )

    def arrays(
        self, cluster: Cluster
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(kp, kd, ki)`` as arrays in cluster-vector order (0 where not given).

        Raises
        ------
        ValueError
            Unknown variable name, non-numeric, negative or non-finite gain.
        """
        out = []
        for what in ("kp", "kd", "ki"):
            arr = _per_variable(cluster, getattr(self, what), f"gains.{what}", 0.0)
            if (arr < 0).any():
                j = int(np.argmax(arr < 0))
                raise ValueError(
                    f"gains.{what}[{cluster.cluster_vars[j]!r}]: expected >= 0, got {arr[j]}"
                )
            out.append(arr)
        return out[0], out[1], out[2]

    def controlled(self, cluster: Cluster) -> tuple[str, ...]:
        """Names of the variables that have a gain, in cluster-vector order."""
        names = set(self.kp) | set(self.kd) | set(self.ki)
        for nm in names:
            cluster.index(nm)
        return tuple(v for v in cluster.cluster_vars if v in names)


@dataclass(frozen=True)
class CommandLimits:
    """Bounds on the commands (safe by default: 1 m/s per robot, as in the paper).

    Parameters
    ----------
    robot_speed : float or None
        Largest translational speed of any robot, m/s. ``None``: unbounded.
    robot_turn_rate : float or None
        Largest ``|thdot|`` of any robot, rad/s. ``None``: unbounded.
    cluster_rate : mapping of str to float
        Per-variable bound on the cluster-space command ``|u_j|`` (m/s or rad/s).

    Examples
    --------
    >>> CommandLimits(robot_speed=0.5, cluster_rate={"thc": 0.1}).robot_speed
    0.5
    """

    robot_speed: float | None = 1.0
    robot_turn_rate: float | None = None
    cluster_rate: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for what in ("robot_speed", "robot_turn_rate"):
            v = getattr(self, what)
            if v is not None and not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ValueError(
                    f"limits.{what}: expected a positive finite number or None, got {v!r}"
                )
        for name, v in self.cluster_rate.items():
            if not (isinstance(v, int | float) and v > 0):
                raise ValueError(f"limits.cluster_rate[{name!r}]: expected > 0, got {v!r}")


@dataclass(frozen=True)
class ControllerState:
    """Everything of the controller that changes from tick to tick.

    Attributes
    ----------
    tick : int
        Number of ticks taken.
    integral : ndarray, shape (N,)
        Integral of the (wrapped) error, per variable (0 where ``ki = 0``).
    e_prev : ndarray or None
        Last error (for the derivative); ``None`` after a reset or lost input.
    de_filtered : ndarray, shape (N,)
        Low-pass filtered error derivative.
    inverse_jacobian : ndarray, InverseJacobianAt or None
        Held J^-1 (dual rate), as the strategy returned it (anything with ``M @ u``);
        ``None`` when it must be re-evaluated.
    condition : float
        Condition number of the held J^-1.
    """

    tick: int
    integral: NDArray[np.float64]
    e_prev: NDArray[np.float64] | None
    de_filtered: NDArray[np.float64]
    inverse_jacobian: NDArray[np.float64] | None = None
    condition: float = math.inf


@dataclass(frozen=True)
class StepInfo:
    """What a tick did, for logs and displays.

    Attributes
    ----------
    dC_cmd : ndarray, shape (N,)
        Cluster-space command actually sent (after every limit and guard).
    error : ndarray, shape (N,)
        Wrapped error ``C_des - C_hat`` (0 for uncontrolled variables).
    condition : float
        Condition number of the J^-1 used (``inf`` at a singular configuration).
    saturated : bool
        A cluster-rate or robot limit cut the command.
    guard_active : bool
        The singularity guard scaled or zeroed the command.
    scale : float
        Overall factor applied by the guard and the robot saturation (1 = untouched).
    reason : str
        ``""`` normally; ``"no input"``, ``"singular"`` or ``"ill-conditioned"`` otherwise.
    """

    dC_cmd: NDArray[np.float64]
    error: NDArray[np.float64]
    condition: float
    saturated: bool
    guard_active: bool
    scale: float = 1.0
    reason: str = ""


_STATE_FIELDS = tuple(f.name for f in fields(ControllerState))
_INFO_FIELDS = tuple(f.name for f in fields(StepInfo))


_new = object.__new__


def _frozen(cls: type, names: tuple[str, ...], *values: Any) -> Any:
    """``cls(*values)`` for a frozen dataclass given every field, in order, already checked.

    Built without the dataclass ``__init__``'s per-field ``object.__setattr__`` calls: the
    servo loop makes two of these every tick.
    """
    obj = object.__new__(cls)
    obj.__dict__.update(zip(names, values, strict=True))
    return obj


# ----------------------------------------------------------------------------- inverse hook
@runtime_checkable
class InverseStrategy(Protocol):
    """How cluster-space commands become robot-space commands (the ``inverse=`` hook).

    ``evaluate(cluster, C)`` returns ``(M, kappa)``: an operator ``M`` with ``dR = M @ u`` at
    cluster pose ``C`` (a dense ndarray, or an :class:`InverseJacobianAt` that applies J^-1
    without forming it) and the condition number the guard should see, or ``(None, inf)``
    when no usable operator exists. The controller holds ``(M, kappa)`` between evaluations
    (``jacobian_every``). ``clusterspace.control.singularity`` adds a damped-least-squares
    strategy (``"dls"``) with :func:`register_inverse`.
    """

    name: str

    def evaluate(self, cluster: Cluster, C: NDArray[np.float64]) -> tuple[Any, float]: ...


class InverseJacobianAt:
    """J^-1 at a held cluster pose, as an operator: ``op @ u`` is ``cluster.robot_velocity(C, u)``.

    It never forms the N x N matrix (for the ``planar`` cluster ``op @ u`` is O(n));
    ``numpy.asarray(op)`` does, on request.

    Parameters
    ----------
    cluster : Cluster
    C : ndarray, shape (N,)
        The evaluation point (copied).

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("planar", n=4)
    >>> C = cl.forward(np.arange(12.0))
    >>> op = InverseJacobianAt(cl, C)
    >>> u = np.ones(12)
    >>> bool(np.allclose(op @ u, cl.inverse_jacobian(C) @ u)), op.shape
    (True, (12, 12))
    """

    __slots__ = ("C", "cluster")

    def __init__(self, cluster: Cluster, C: NDArray[np.float64]) -> None:
        self.cluster = cluster
        self.C = np.array(C, dtype=float)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.cluster.size, self.cluster.size)

    def __matmul__(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.cluster.robot_velocity(self.C, u)

    def __array__(self, dtype: Any = None, copy: Any = None) -> NDArray[np.float64]:
        M = self.cluster.inverse_jacobian(self.C)
        return M if dtype is None else M.astype(dtype)


class ExactInverse:
    """The analytic inverse Jacobian J^-1(C) (paper Eq. 11) and its 2-norm condition number.

    For a small cluster (``cluster.size <= dense_limit``) the matrix is formed (from the
    generated closed form) and its singular values give ``kappa``. For a larger one J^-1 is an
    :class:`InverseJacobianAt` operator (``cluster.robot_velocity``) and ``kappa`` is
    ``cluster.condition(C)``: for the ``planar`` cluster both are O(n) in time and memory.

    Parameters
    ----------
    dense_limit : int
        Largest cluster vector size for which the matrix is formed.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> M, kappa = ExactInverse().evaluate(cs.cluster("line2"), np.array([0, 0, 0, 0, 0, 1.0]))
    >>> M.shape, bool(kappa < 10)
    ((6, 6), True)
    """

    name = "exact"

    def __init__(self, dense_limit: int = 32) -> None:
        self.dense_limit = int(dense_limit)

    def evaluate(self, cluster: Cluster, C: NDArray[np.float64]) -> tuple[Any, float]:
        if cluster.size > self.dense_limit:
            kappa = float(cluster.condition(C))
            if not math.isfinite(kappa):
                return None, math.inf
            return InverseJacobianAt(cluster, C), kappa
        try:
            Ji = cluster.inverse_jacobian(C)
        except SingularConfigurationError:
            return None, math.inf
        kappa = condition_number(Ji)
        if not math.isfinite(kappa):
            return None, math.inf
        return Ji, kappa


def _checked_svals_kernel() -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """numpy's singular-value gufunc without the ``np.linalg.svd`` wrapper (half the cost at
    9x9), if this numpy has it and it agrees with the public function; else the public one."""

    def public(a: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.linalg.svd(a, compute_uv=False)

    try:
        from numpy.linalg import _umath_linalg

        kernel = _umath_linalg.svd
        probe = np.array([[3.0, 1.0, 0.0], [0.5, 2.0, 0.1], [0.0, 0.2, 1.0]])
        if np.allclose(kernel(probe), public(probe), rtol=1e-12, atol=0):
            return kernel
    except Exception:  # any failure means: use the public function
        pass
    return public


_singular_values = _checked_svals_kernel()


def condition_number(M: NDArray[np.float64]) -> float:
    """2-norm condition number ``sigma_max / sigma_min`` of a square matrix, from numpy's SVD
    (the reference); ``inf`` where ``sigma_min = 0`` or the ratio overflows.

    Examples
    --------
    >>> condition_number(np.diag([4.0, 2.0, 0.5]))
    8.0
    """
    s = _singular_values(M)  # largest first
    kappa = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
    return kappa if math.isfinite(kappa) else math.inf


def jacobi_condition(M: NDArray[np.float64]) -> float:
    """:func:`condition_number` by one-sided Jacobi rotations
    (:func:`jacobi_extreme_singular_values`), the form compiled into the fused tick."""
    hi, lo = jacobi_extreme_singular_values(M)
    kappa = hi / lo if lo > 0.0 else math.inf
    return kappa if math.isfinite(kappa) else math.inf


def jacobi_extreme_singular_values(M: NDArray[np.float64]) -> tuple[float, float]:
    """``(sigma_max, sigma_min)`` of a square (or tall: rows >= columns) matrix by one-sided
    Jacobi rotations (Hestenes).

    LAPACK's SVD costs tens of microseconds on a 9 x 9 matrix in call overhead alone; these
    plain loops, compiled, take a few. The columns of a copy of ``M`` are rotated pairwise
    until all are orthogonal (a sweep that finds no pair further than ``1e-8`` from
    orthogonal ends it: convergence is quadratic, so the last rotations moved the norms by
    rounding only); the singular values are then their norms
    (:func:`jacobi_column_extremes`). One-sided Jacobi computes small singular values to high
    relative accuracy, at least as accurately as the SVD. Non-finite ``M`` gives ``(inf, 0)``.
    """
    m, n = M.shape  # m >= n
    U = np.empty((n, m))  # U[j] is column j of M (rows are contiguous), d[j] its squared norm
    d = np.zeros(n)
    for i in range(m):
        for j in range(n):
            v = M[i, j]
            if not math.isfinite(v):
                return math.inf, 0.0
            U[j, i] = v
            d[j] += v * v
    return jacobi_column_extremes(U, d)


def jacobi_column_extremes(U: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[float, float]:
    """The rotations of :func:`jacobi_extreme_singular_values` on the columns ``U[j]`` of a
    finite matrix (stored as the rows of ``U``, ``(n, m)``) whose squared norms are ``d[j]``;
    both are overwritten. Returns ``(sigma_max, sigma_min)``."""
    n, m = U.shape
    for _sweep in range(80):
        off = 0.0  # largest |cos| of the angle between two columns in this sweep
        for i in range(n - 1):
            for j in range(i + 1, n):
                a, b = d[i], d[j]
                if a == 0.0 or b == 0.0:
                    continue
                g = 0.0
                for k in range(m):
                    g += U[i, k] * U[j, k]
                cos = abs(g) / (math.sqrt(a) * math.sqrt(b))
                if cos <= 1e-15:
                    continue
                off = max(off, cos)
                # t = tan of the rotation: the smaller root of t^2 + 2 zeta t - 1 with
                # zeta = (b - a) / (2 g), as 2 g / (|b - a| + sqrt((b - a)^2 + 4 g^2)) signed
                # by b - a (one division and one root on the sweep's chain, not two each);
                # zeta's form where those squares would overflow or lose digits to underflow
                ba = b - a
                if 1e-145 < max(abs(ba), 2.0 * abs(g)) < 1e150:
                    root = math.sqrt(ba * ba + 4.0 * g * g)
                    t = (2.0 * g if ba >= 0.0 else -2.0 * g) / (abs(ba) + root)
                else:
                    zeta = ba / (2.0 * g)
                    t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for k in range(m):
                    x, y = U[i, k], U[j, k]
                    U[i, k] = c * x - sn * y
                    U[j, k] = sn * x + c * y
                d[i], d[j] = max(a - t * g, 0.0), max(b + t * g, 0.0)  # (rounding below 0)
        for i in range(n):  # the norms afresh (no drift from the updates)
            acc = 0.0
            for k in range(m):
                acc += U[i, k] * U[i, k]
            d[i] = acc
        # Convergence is quadratic: after a sweep whose columns were all within 1e-8 of
        # orthogonal, the norms are the singular values to rounding (errors O(off^2)).
        if off <= 1e-8:
            break
    hi, lo = 0.0, math.inf
    for i in range(n):
        hi, lo = max(hi, d[i]), min(lo, d[i])
    return math.sqrt(hi), math.sqrt(lo)


def heading_reduced_condition(M: NDArray[np.float64]) -> float:
    """:func:`condition_number` of a J^-1 whose robot headings are ``theta_i = w C + phi_i``
    (the same ``w`` for every robot, ``phi_i`` a cluster variable moving heading i only),
    from a smaller matrix: exact, and a fraction of the work of :func:`jacobi_condition`.

    With the rows split into positions ``P`` and headings, the columns into the ``phi`` and
    the rest, ``J^-1 = [[A, 0], [1 w, I]]``. An orthogonal change of the ``phi`` (and heading)
    coordinates whose first axis is ``1 / sqrt(n)`` turns it into
    ``diag([[A, 0], [sqrt(n) w, 1]], I_(n-1))``: the singular values are ``n - 1`` ones and
    those of the ``(N - n + 1)``-square block. A column of that block that is orthogonal to
    all the others (``ORTHO``: constant columns such as the centroid's, see
    :func:`heading_structure`) is a singular value by itself, its norm; the rotations run on
    the other columns only (``KEEP``). The index arrays ``POS``, ``HEAD``, ``KEEP`` and the
    norms ``ORTHO`` are globals set per cluster in the compiled copy.
    """
    n_pos = POS.size  # noqa: F821 (globals of the compiled copy)
    for i in range(M.shape[0]):  # (a NaN in a left-out column must show too)
        for j in range(M.shape[1]):
            if not math.isfinite(M[i, j]):
                return math.inf
    k = KEEP.size + 1  # noqa: F821
    # the block's columns, as the rows of U (jacobi_column_extremes), and their squared norms
    U = np.empty((k, n_pos + 1))
    d = np.zeros(k)
    root = math.sqrt(HEAD.size)  # noqa: F821
    for c in range(k - 1):
        acc = 0.0
        for r in range(n_pos):
            v = M[POS[r], KEEP[c]]  # noqa: F821
            U[c, r] = v
            acc += v * v
        v = root * M[HEAD[0], KEEP[c]]  # noqa: F821
        U[c, n_pos] = v
        d[c] = acc + v * v
    for r in range(n_pos):
        U[k - 1, r] = 0.0
    U[k - 1, n_pos] = 1.0
    d[k - 1] = 1.0
    hi, lo = jacobi_column_extremes(U, d)
    hi, lo = max(hi, 1.0), min(lo, 1.0)
    for c in range(ORTHO.size):  # noqa: F821
        hi, lo = max(hi, ORTHO[c]), min(lo, ORTHO[c])  # noqa: F821
    kappa = hi / lo if lo > 0.0 else math.inf
    return kappa if math.isfinite(kappa) else math.inf


def _constant_entries(kernel: Any, N: int) -> NDArray[np.float64] | None:
    """The ``N x N`` matrix a generated scalar kernel returns, its constant entries as
    numbers and NaN where an entry is an expression; None without the source."""
    import ast
    import inspect

    try:
        tree = ast.parse(inspect.getsource(kernel))
    except (OSError, TypeError):
        return None
    ret = [node for node in ast.walk(tree) if isinstance(node, ast.Return)]
    if len(ret) != 1 or not isinstance(ret[0].value, ast.List):
        return None
    if len(ret[0].value.elts) != N * N:
        return None
    const = np.full((N, N), np.nan)  # NaN: an expression, not a constant
    for k, elt in enumerate(ret[0].value.elts):
        try:
            const[k // N, k % N] = float(ast.literal_eval(elt))
        except (ValueError, TypeError, SyntaxError):
            pass
    return const


def heading_structure(cluster: Cluster) -> dict[str, NDArray[Any]] | None:
    """The index arrays of :func:`heading_reduced_condition` for ``cluster``, read off the
    constant entries of its generated J^-1 and J kernels (their source), or None where the
    structure does not hold or the source is not available (then the full Jacobi runs).

    Requires: each heading row is ``e_phi_i`` on the ``phi`` columns and the same constants
    on the others; positions do not depend on the ``phi`` (constant 0). A column ``c`` of
    the rest is left out of the rotations (``ORTHO``: its norm) where it is constant and row
    ``c`` of J is a constant multiple of it: then ``J J^-1 = I`` makes it orthogonal to every
    other column of J^-1 (the centroid's ``xc``, ``yc`` of every built-in).
    """
    N = cluster.size
    const = _constant_entries(getattr(cluster, "_inverse_jacobian1", None), N)
    if const is None:
        return None
    head = np.flatnonzero(cluster.robot_angle_mask)
    pos = np.flatnonzero(~cluster.robot_angle_mask)
    if head.size < 2:
        return None
    phi = []
    for h in head:  # the phi column of heading h: constant e_h
        cols = [c for c in range(N) if np.array_equal(const[:, c], np.eye(N)[h])]
        if len(cols) != 1:
            return None
        phi.append(cols[0])
    rest = np.array([c for c in range(N) if c not in phi])
    shared = const[np.ix_(head, rest)]
    if np.isnan(shared).any() or not (shared == shared[0]).all() or rest.size != pos.size:
        return None
    J = _constant_entries(getattr(cluster, "_jacobian1", None), N)
    keep, ortho = [], []
    for c in rest:
        col = const[:, c]
        row = J[c] if J is not None else np.full(N, np.nan)
        big = np.flatnonzero(col)
        if (not np.isnan(col).any() and not np.isnan(row).any() and big.size
                and row[big[0]] != 0.0
                and np.allclose(row, row[big[0]] / col[big[0]] * col, rtol=1e-14, atol=0)):
            ortho.append(float(np.sqrt(np.sum(col * col))))
        else:
            keep.append(int(c))
    return {"POS": pos, "HEAD": head, "PHI": np.array(phi), "REST": rest,
            "KEEP": np.array(keep, dtype=np.int64), "ORTHO": np.array(ortho, dtype=float)}


INVERSE_STRATEGIES: dict[str, Callable[[], InverseStrategy]] = {"exact": ExactInverse}


def register_inverse(name: str, factory: Callable[[], InverseStrategy]) -> None:
    """Make ``ClusterController(..., inverse=name)`` use ``factory()`` as its strategy.

    Examples
    --------
    >>> register_inverse("exact-again", ExactInverse)
    >>> "exact-again" in INVERSE_STRATEGIES
    True
    >>> del INVERSE_STRATEGIES["exact-again"]
    """
    if not isinstance(name, str) or not name:
        raise ValueError("inverse strategy name: expected a non-empty string")
    INVERSE_STRATEGIES[name] = factory


# ----------------------------------------------------------------------------- extra terms
class TermContext:
    """What an extra term sees at a tick (the ``extra_terms=`` hook).

    Attributes
    ----------
    cluster : Cluster
    C_hat, C_des, dC_des : ndarray, shape (N,)
    error : ndarray, shape (N,)
        Wrapped error (0 on uncontrolled variables).
    dt : float
    tick : int
    R_hat : ndarray, shape (N,)
        Robot poses implied by ``C_hat`` (INVKIN), computed on first use.
    """

    __slots__ = ("C_des", "C_hat", "_R_hat", "cluster", "dC_des", "dt", "error", "tick")

    def __init__(self, cluster, C_hat, C_des, dC_des, error, dt, tick) -> None:
        self.cluster = cluster
        self.C_hat = C_hat
        self.C_des = C_des
        self.dC_des = dC_des
        self.error = error
        self.dt = dt
        self.tick = tick
        self._R_hat: NDArray[np.float64] | None = None

    @property
    def R_hat(self) -> NDArray[np.float64]:
        if self._R_hat is None:
            self._R_hat = self.cluster.inverse(self.C_hat)
        return self._R_hat


@dataclass(frozen=True)
class ExtraTerm:
    """A callable ``fn(ctx: TermContext) -> ndarray (N,)`` added in cluster or robot space."""

    fn: Callable[[TermContext], ArrayLike]
    space: str = "cluster"

    def __post_init__(self) -> None:
        if self.space not in ("cluster", "robot"):
            raise ValueError(f"extra term space: expected 'cluster' or 'robot', got {self.space!r}")

    def __call__(self, ctx: TermContext) -> ArrayLike:
        return self.fn(ctx)


def cluster_term(fn: Callable[[TermContext], ArrayLike]) -> ExtraTerm:
    """Wrap ``fn`` as a term added to the cluster-space command ``u`` (before J^-1)."""
    return ExtraTerm(fn, "cluster")


def robot_term(fn: Callable[[TermContext], ArrayLike]) -> ExtraTerm:
    """Wrap ``fn`` as a term added to the robot-space command ``dR`` (after J^-1).

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("line2")
    >>> push = robot_term(lambda ctx: np.array([0.1, 0, 0, 0, 0, 0]))
    >>> ctrl = ClusterController(cl, gains=Gains(kp={"d": 1.0}), extra_terms=[push])
    >>> C = np.array([0, 0, 0, 0, 0, 1.0])
    >>> dR, _, _ = ctrl.step(ctrl.initial_state(), C, C, np.zeros(6), 0.1)
    >>> dR.round(3).tolist()
    [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    return ExtraTerm(fn, "robot")


# ----------------------------------------------------------------------------- the law
# Rows of ClusterController.law: the per-variable constants of the law, cluster-vector order.
ANGLE, CONTROLLED, FEEDFORWARD, KP, KD, KI, I_BOUND, RATE = range(8)
LAW_ROWS = ("angle", "controlled", "feedforward", "kp", "kd", "ki", "i_bound", "rate")


def select(
    mask: NDArray[np.bool_], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``numpy.where(mask, a, b)`` for 1-D arrays of one length: the law's element choice.

    Compiled, it is :func:`select_loop` (numba's ``where`` broadcasts generically and costs
    several times the rest of a small law).
    """
    return np.where(mask, a, b)


def select_loop(
    mask: NDArray[np.bool_], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """:func:`select` as a loop, the form compiled into the law kernels."""
    out = np.empty(a.size)
    for i in range(a.size):
        out[i] = a[i] if mask[i] else b[i]
    return out


def wrap_selected(mask: NDArray[np.bool_], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` with the entries under ``mask`` wrapped onto (-pi, pi] (:func:`base.wrap_angle`):
    the law's angle errors. Compiled, it is :func:`wrap_selected_loop`, which wraps only those
    entries."""
    return select(mask, wrap_angle_array(a), a)


def wrap_selected_loop(mask: NDArray[np.bool_], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`wrap_selected` as a loop of :func:`base.wrap_angle_float` (the same formula, bit
    for bit), the form compiled into the law kernels."""
    out = np.empty(a.size)
    for i in range(a.size):
        out[i] = wrap_angle_float(a[i]) if mask[i] else a[i]
    return out


def cluster_law(
    law: NDArray[np.float64],
    C_hat: NDArray[np.float64],
    C_des: NDArray[np.float64],
    dC_des: NDArray[np.float64],
    e_prev: NDArray[np.float64],
    de_prev: NDArray[np.float64],
    integral: NDArray[np.float64],
    dt: float,
    d_filter_s: float,
    has_prev: bool,
) -> tuple[bool, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
           NDArray[np.float64]]:
    """Steps 1-3 of a tick: the input check, the wrapped error, the PID law with feed-forward.

    Returns ``(ok, e, u, de_filtered, integral_next)``. ``ok`` is False (and the arrays zero)
    when ``C_hat`` or ``C_des`` holds NaN or inf. ``integral_next`` is the integrated error
    bounded by ``i_limit / ki`` (0 where ``ki = 0``), which anti-windup may still refuse.
    """
    if not (np.isfinite(C_hat).all() and np.isfinite(C_des).all()):
        z = np.zeros_like(C_hat)
        return False, z, z, z, z
    angle = law[ANGLE] > 0.0
    e = C_des - C_hat
    e = wrap_selected(angle, e) * law[CONTROLLED]
    if has_prev:
        de = e - e_prev
        de = wrap_selected(angle, de)
        alpha = dt / (d_filter_s + dt) if d_filter_s > 0.0 else 1.0
        de_f = de_prev + alpha * (de / dt - de_prev)
    else:
        de_f = np.zeros_like(e)
    u = law[FEEDFORWARD] * dC_des + law[KP] * e + law[KD] * de_f + law[KI] * integral
    bound = law[I_BOUND]
    i_next = select(law[KI] > 0.0, np.minimum(np.maximum(integral + e * dt, -bound), bound),
                    np.zeros_like(e))
    return True, e, u, de_f, i_next


def cluster_rate_limit(
    law: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], bool]:
    """Step 5: ``|u_j| <= rate_j``. Returns the limited command and whether it cut any."""
    rate = law[RATE]
    u_sat = np.minimum(np.maximum(u, -rate), rate)
    return u_sat, bool((u_sat != u).any())


def robot_limits_and_windup(
    law: NDArray[np.float64],
    dR: NDArray[np.float64],
    u_sat: NDArray[np.float64],
    u_raw: NDArray[np.float64],
    e: NDArray[np.float64],
    integral: NDArray[np.float64],
    i_next: NDArray[np.float64],
    layout: NDArray[np.int64],
    speed: float,
    turn_rate: float,
    scale: float,
    saturated: bool,
    guard: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float, bool, bool]:
    """Steps 9-10: one factor for every robot's speed and turn rate, then anti-windup.

    ``layout[k]`` says what entry ``k`` of a robot's block of the robot vector is (1:
    translation, 0: rotation); ``speed``/``turn_rate`` may be ``inf``. ``scale`` is the
    guard's factor so far; ``saturated`` and ``guard`` say whether the cluster-rate limit or the
    guard cut the command.

    Returns ``(dR, dC_cmd, integral, scale, saturated, finite)``; a non-finite ``dR`` becomes
    zero (``finite`` False, scale 0).
    """
    finite = bool(np.isfinite(dR).all())
    s = 1.0
    if not finite:
        dR = np.zeros_like(dR)
        s = 0.0
    else:
        blocks = dR.reshape(dR.size // layout.size, layout.size)
        v2 = np.zeros(blocks.shape[0])
        w = np.zeros(blocks.shape[0])
        for k in range(layout.size):
            if layout[k] == 1:
                v2 = v2 + blocks[:, k] * blocks[:, k]
            else:
                w = np.maximum(w, np.abs(blocks[:, k]))
        v2max = v2.max()
        if v2max > speed * speed:
            if v2max == np.inf:  # a square overflowed: the same norm, scaled first
                big = np.abs(dR).max()
                v2max = 0.0
                for i in range(blocks.shape[0]):
                    acc = 0.0
                    for k in range(layout.size):
                        if layout[k] == 1:
                            acc += (blocks[i, k] / big) ** 2
                    v2max = max(v2max, acc)
                s = speed / (big * np.sqrt(v2max))
            else:
                s = speed / np.sqrt(v2max)
        wmax = w.max()
        if wmax * s > turn_rate:
            s = turn_rate / wmax
        if s < 1.0:
            dR = dR * s
            saturated = True
    scale = scale * s
    dC_cmd = u_sat * scale
    if saturated or guard or not finite:
        # conditional integration: freeze variables whose command was cut while pushing in
        # the direction of their error (the integrator would only wind up)
        frozen = (np.abs(dC_cmd) < np.abs(u_raw) - 1e-12) & (np.sign(e) == np.sign(u_raw))
        i_next = select(frozen, integral, i_next)
    return dR, dC_cmd, i_next, float(scale), saturated, finite


#: What a tick did (``StepInfo.reason``), by the code the kernels return.
REASONS = ("", "no input", "singular", "ill-conditioned")
OK, NO_INPUT, SINGULAR, ILL_CONDITIONED = range(4)


def singularity_guard(
    dR: NDArray[np.float64], usable: bool, kappa: float, condition_limit: float
) -> tuple[NDArray[np.float64], bool, int, float]:
    """Step 7: the singularity guard on ``dR = J^-1 u``.

    No usable J^-1 (``usable`` False): zero command, reason :data:`SINGULAR`. Above
    ``condition_limit`` the command fades as ``condition_limit / kappa`` (reason
    :data:`ILL_CONDITIONED`); ``condition_limit = inf`` for a strategy that bounds its own
    gains. Returns ``(dR, guard, reason, scale)``.
    """
    if not usable:
        return np.zeros_like(dR), True, SINGULAR, 0.0
    if kappa > condition_limit:
        scale = condition_limit / kappa
        return dR * scale, True, ILL_CONDITIONED, scale
    return dR, False, OK, 1.0


# ----------------------------------------------------------------------------- into forms
# The law kernels above again, writing into arrays the caller gives (no array made per call):
# the forms compiled into the fused tick, where a 3-robot tick's arithmetic costs less than
# numba's allocation of the dozen small arrays the forms above make. The same operations on
# each element in the same order, so the values are the same; tests compare them.
def cluster_law_into(
    law: NDArray[np.float64],
    C_hat: NDArray[np.float64],
    C_des: NDArray[np.float64],
    dC_des: NDArray[np.float64],
    e_prev: NDArray[np.float64],
    de_prev: NDArray[np.float64],
    integral: NDArray[np.float64],
    dt: float,
    d_filter_s: float,
    has_prev: bool,
    e: NDArray[np.float64],
    u: NDArray[np.float64],
    de_f: NDArray[np.float64],
    i_next: NDArray[np.float64],
) -> bool:
    """:func:`cluster_law` into ``e``, ``u``, ``de_f``, ``i_next`` (zero when it returns
    False: no input); returns its ``ok``."""
    N = C_hat.size
    for k in range(N):
        if not (math.isfinite(C_hat[k]) and math.isfinite(C_des[k])):
            for j in range(N):
                e[j] = 0.0
                u[j] = 0.0
                de_f[j] = 0.0
                i_next[j] = 0.0
            return False
    alpha = dt / (d_filter_s + dt) if d_filter_s > 0.0 else 1.0
    for k in range(N):
        angle = law[ANGLE, k] > 0.0
        ek = C_des[k] - C_hat[k]
        if angle:
            ek = wrap_angle_float(ek)
        ek = ek * law[CONTROLLED, k]
        if has_prev:
            dek = ek - e_prev[k]
            if angle:
                dek = wrap_angle_float(dek)
            dfk = de_prev[k] + alpha * (dek / dt - de_prev[k])
        else:
            dfk = 0.0
        u[k] = (law[FEEDFORWARD, k] * dC_des[k] + law[KP, k] * ek + law[KD, k] * dfk
                + law[KI, k] * integral[k])
        if law[KI, k] > 0.0:
            bound = law[I_BOUND, k]
            i_next[k] = np.minimum(np.maximum(integral[k] + ek * dt, -bound), bound)
        else:
            i_next[k] = 0.0
        e[k] = ek
        de_f[k] = dfk
    return True


def cluster_rate_limit_into(
    law: NDArray[np.float64], u: NDArray[np.float64], u_sat: NDArray[np.float64]
) -> bool:
    """:func:`cluster_rate_limit` into ``u_sat``; returns whether it cut any."""
    cut = False
    for k in range(u.size):
        rate = law[RATE, k]
        u_sat[k] = np.minimum(np.maximum(u[k], -rate), rate)
        cut = cut or u_sat[k] != u[k]
    return cut


def singularity_guard_into(
    dR: NDArray[np.float64], usable: bool, kappa: float, condition_limit: float
) -> tuple[bool, int, float]:
    """:func:`singularity_guard` on ``dR`` in place; returns ``(guard, reason, scale)``."""
    if not usable:
        for k in range(dR.size):
            dR[k] = 0.0
        return True, SINGULAR, 0.0
    if kappa > condition_limit:
        scale = condition_limit / kappa
        for k in range(dR.size):
            dR[k] = dR[k] * scale
        return True, ILL_CONDITIONED, scale
    return False, OK, 1.0


def robot_limits_and_windup_into(
    law: NDArray[np.float64],
    dR: NDArray[np.float64],
    u_sat: NDArray[np.float64],
    u_raw: NDArray[np.float64],
    e: NDArray[np.float64],
    integral: NDArray[np.float64],
    i_next: NDArray[np.float64],
    layout: NDArray[np.int64],
    speed: float,
    turn_rate: float,
    scale: float,
    saturated: bool,
    guard: bool,
    dC_cmd: NDArray[np.float64],
) -> tuple[float, bool, bool]:
    """:func:`robot_limits_and_windup` with ``dR`` and ``i_next`` updated in place and the
    commanded cluster rates written into ``dC_cmd``; returns ``(scale, saturated, finite)``."""
    finite = True
    for k in range(dR.size):
        if not math.isfinite(dR[k]):
            finite = False
    s = 1.0
    L = layout.size
    n = dR.size // L
    if not finite:
        for k in range(dR.size):
            dR[k] = 0.0
        s = 0.0
    else:
        v2max = -math.inf
        wmax = -math.inf
        for i in range(n):
            v2 = 0.0
            w = 0.0
            for k in range(L):
                x = dR[i * L + k]
                if layout[k] == 1:
                    v2 = v2 + x * x
                else:
                    w = np.maximum(w, abs(x))
            v2max = max(v2max, v2)
            wmax = max(wmax, w)
        if v2max > speed * speed:
            if v2max == math.inf:  # a square overflowed: the same norm, scaled first
                big = 0.0
                for k in range(dR.size):
                    big = max(big, abs(dR[k]))
                v2max = 0.0
                for i in range(n):
                    acc = 0.0
                    for k in range(L):
                        if layout[k] == 1:
                            acc += (dR[i * L + k] / big) ** 2
                    v2max = max(v2max, acc)
                s = speed / (big * np.sqrt(v2max))
            else:
                s = speed / np.sqrt(v2max)
        if wmax * s > turn_rate:
            s = turn_rate / wmax
        if s < 1.0:
            for k in range(dR.size):
                dR[k] = dR[k] * s
            saturated = True
    scale = scale * s
    for k in range(u_sat.size):
        dC_cmd[k] = u_sat[k] * scale
    if saturated or guard or not finite:
        # conditional integration (robot_limits_and_windup)
        for k in range(u_sat.size):
            if (abs(dC_cmd[k]) < abs(u_raw[k]) - 1e-12) and np.sign(e[k]) == np.sign(u_raw[k]):
                i_next[k] = integral[k]
    return float(scale), saturated, finite


# Entries of ClusterController's tick constants (``_config``), for the fused tick.
D_FILTER, SPEED, TURN_RATE, CONDITION_LIMIT = range(4)


def control_tick(
    law: NDArray[np.float64],
    config: NDArray[np.float64],
    C_hat: NDArray[np.float64],
    C_des: NDArray[np.float64],
    dC_des: NDArray[np.float64],
    e_prev: NDArray[np.float64],
    de_prev: NDArray[np.float64],
    integral: NDArray[np.float64],
    has_prev: bool,
    dt: float,
    Ji_held: NDArray[np.float64],
    kappa_held: float,
    evaluate: bool,
    layout: NDArray[np.int64],
    out: NDArray[np.float64],
) -> tuple[int, float, float, bool, bool]:
    """Steps 1-10 of a tick (module docstring, paper Fig. 2) in one compiled call: the law
    kernels composed with a cluster's generated closed-form J^-1 (``inverse_jacobian1_into``,
    a global replaced per cluster in the compiled copy, see :func:`compiled_tick`) and its
    condition number. For the ``"exact"`` strategy on a dense J^-1, without extra terms.

    ``out`` (overwritten each tick: the servo passes its own reused array; shape
    ``(5 + N, N)``, or ``(5, N)`` when J^-1 is held) receives
    the rows ``dR, dC_cmd, error, de_filtered, integral`` and, when ``evaluate``, J^-1.
    Returns ``(reason, kappa, scale, saturated, guard)``; ``reason`` indexes :data:`REASONS`.
    """
    N = C_hat.size
    # 1. input check: NaN/inf in dC_des means no feed-forward (in C_hat or C_des: no input)
    for k in range(N):
        if not math.isfinite(dC_des[k]):
            dC_des = np.zeros(N)
            break
    # 2-3. wrapped error, PID law with feed-forward: e, de_f and the integral into their rows
    # of out; the raw and the rate-limited command into one work array
    work = np.empty((2, N))
    u, u_sat = work[0], work[1]
    e, de_f, i_next = out[2], out[3], out[4]
    if not cluster_law_into(law, C_hat, C_des, dC_des, e_prev, de_prev, integral, dt,
                            config[D_FILTER], has_prev, e, u, de_f, i_next):
        return NO_INPUT, math.inf, 0.0, False, False
    # 5. cluster-rate saturation
    saturated = cluster_rate_limit_into(law, u, u_sat)
    # 6. J^-1 and its condition number, or the held ones (dual rate)
    if evaluate:
        Ji = out[5:]
        # the cluster's generated kernel, straight into its rows of out (a view: contiguous)
        inverse_jacobian1_into(C_hat, Ji.reshape(N * N))  # noqa: F821
        kappa = condition_number(Ji)
    else:
        Ji, kappa = Ji_held, kappa_held
    # 7. dR = J^-1 u_sat (a loop: BLAS's call costs more than 81 products), singularity guard
    dR = out[0]
    for i in range(N):
        acc = 0.0
        for j in range(N):
            acc += Ji[i, j] * u_sat[j]
        dR[i] = acc
    guard, reason, scale = singularity_guard_into(dR, math.isfinite(kappa), kappa,
                                                  config[CONDITION_LIMIT])
    # 9-10. robot speed and turn-rate limits (one factor), anti-windup
    scale, saturated, finite = robot_limits_and_windup_into(
        law, dR, u_sat, u, e, integral, i_next, layout, config[SPEED], config[TURN_RATE], scale,
        saturated, guard, out[1])
    if not finite:  # never NaN or inf
        guard = True
        if reason == OK:
            reason = SINGULAR
    return reason, kappa, scale, saturated, guard


_COMPILED_TICKS: dict[str, Any] = {}


def compiled_condition(cluster: Cluster) -> Any:
    """The compiled condition number the fused tick uses on ``cluster``'s J^-1:
    :func:`heading_reduced_condition` where :func:`heading_structure` finds the structure,
    else :func:`jacobi_condition`. Needs numba (:func:`law_kernels`)."""
    kernels = law_kernels("numba")
    structure = heading_structure(cluster)
    if structure is None:
        return kernels.jacobi_condition
    key = code_digest(cluster._inverse_jacobian1)
    return jit_kernel(heading_reduced_condition, variant=key, error_model="numpy",
                      replace={**structure,
                               "jacobi_column_extremes": kernels.jacobi_column_extremes},
                      cache=_has_source_file(cluster._inverse_jacobian1))


def _has_source_file(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` comes from a file (a built-in's stored kernel), not from source generated
    at run time (a user definition): only the former may go to numba's disk cache, where
    another process's kernel of the same name could be found instead."""
    return os.path.isfile(fn.__code__.co_filename)


def compiled_tick(cluster: Cluster) -> Any | None:
    """:func:`control_tick` compiled by numba for ``cluster``'s generated J^-1 kernel (shared by
    every cluster with the same kernel), or None: no numba, ``CLUSTERSPACE_JIT=0``, or a
    cluster without a scalar closed-form J^-1 (``planar``, relabelled, compass convention)."""
    k1 = getattr(cluster, "_inverse_jacobian1", None)
    if k1 is None or cluster._conv is not None:
        return None
    kernels = law_kernels("auto")
    if kernels.backend != "numba":
        return None
    key = code_digest(k1)
    if key not in _COMPILED_TICKS:
        replace = {name: getattr(kernels, name) for name in LAW_KERNELS}
        replace["condition_number"] = compiled_condition(cluster)
        cache = _has_source_file(k1)
        replace["inverse_jacobian1_into"] = _compiled_inverse_jacobian_into(k1, key, cache)
        _COMPILED_TICKS[key] = jit_kernel(control_tick, replace=replace, variant=key,
                                          error_model="numpy", cache=cache)
    return _COMPILED_TICKS[key]


def _list_into(C: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """A generated J^-1 kernel that returns a list (``inverse_jacobian1``, a global replaced
    in the compiled copy) written into ``out``: for kernels generated before the emitter
    wrote ``inverse_jacobian1_into``."""
    values = inverse_jacobian1(C)  # noqa: F821
    for k in range(out.size):
        out[k] = values[k]


def _compiled_inverse_jacobian_into(k1: Callable[..., Any], key: str, cache: bool) -> Any:
    """The ``_into`` form of the generated J^-1 kernel ``k1`` (``inverse_jacobian1_into``
    beside it in its module) compiled, or :func:`_list_into` on ``k1`` where there is none."""
    into = k1.__globals__.get(k1.__name__ + "_into")
    if into is not None:
        return jit_kernel(into, error_model="numpy", cache=cache)
    return jit_kernel(_list_into, variant=key, error_model="numpy", cache=cache,
                      replace={"inverse_jacobian1": jit_kernel(k1, error_model="numpy",
                                                               cache=cache)})


LAW_KERNELS = ("cluster_law", "cluster_rate_limit", "singularity_guard",
               "robot_limits_and_windup", "cluster_law_into", "cluster_rate_limit_into",
               "singularity_guard_into", "robot_limits_and_windup_into")
BACKENDS = ("auto", "numba", "numpy")
_COMPILED: dict[str, SimpleNamespace | None] = {}


def law_kernels(backend: str = "auto") -> SimpleNamespace:
    """The law's kernels (:data:`LAW_KERNELS`): plain numpy functions, or the same functions
    compiled by numba.

    ``"numpy"`` gives the functions of this module; ``"auto"`` the compiled ones when numba is
    installed and ``CLUSTERSPACE_JIT`` is not ``0``, else the plain ones; ``"numba"`` the
    compiled ones or ``ValueError``. Compiled on a machine's first use (a few seconds) and
    cached on disk by numba (``cache=True``), loaded from there afterwards. The attribute
    ``backend`` says which one it is.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    plain = SimpleNamespace(backend="numpy", **{k: _quiet(globals()[k]) for k in LAW_KERNELS})
    if backend == "numpy":
        return plain
    if "numba" not in _COMPILED:
        _COMPILED["numba"] = _compile_kernels()
    compiled = _COMPILED["numba"]
    if compiled is None:
        if backend == "numba":
            raise ValueError("backend: 'numba' needs numba (pip install numba), "
                             "and CLUSTERSPACE_JIT not set to 0")
        return plain
    return compiled


def _quiet(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` without numpy's floating-point warnings (the tick handles inf and NaN itself)."""

    @functools.wraps(fn)
    def quiet(*args: Any) -> Any:
        with np.errstate(all="ignore"):
            return fn(*args)

    return quiet


def _compile_kernels() -> SimpleNamespace | None:
    """The kernels compiled by numba, or None without it (or with ``CLUSTERSPACE_JIT=0``)."""
    if os.environ.get("CLUSTERSPACE_JIT", "1") == "0":
        return None
    try:
        import numba
    except ImportError:
        return None

    def jit(fn: Callable[..., Any]) -> Any:
        try:
            return numba.njit(cache=True)(fn)
        except RuntimeError:  # no writable cache directory: compile in every process
            return numba.njit(fn)

    # the kernels call select and wrap_selected: compiled code calls their loop forms
    choose = jit(select_loop)
    wrap_float = jit(wrap_angle_float)
    g = {**wrap_selected_loop.__globals__, "wrap_angle_float": wrap_float}
    clone = types.FunctionType(wrap_selected_loop.__code__, g, "wrap_selected_loop")
    clone.__qualname__ = f"wrap_selected_loop_{kernel_digest(wrap_selected_loop)}"
    clone.__module__ = wrap_selected_loop.__module__
    wrap = jit(clone)
    out = {"select": choose, "wrap_selected": wrap}
    for name in LAW_KERNELS:
        fn = globals()[name]
        g = {**fn.__globals__, "wrap_selected": wrap, "select": choose,
             "wrap_angle_float": wrap_float}
        clone = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__)
        # named by its code and its helpers' (numba's cache sees only this file)
        clone.__qualname__ = f"{fn.__qualname__}_{kernel_digest(fn, g)}"
        clone.__module__ = fn.__module__
        out[name] = jit(clone)
    columns = jit(jacobi_column_extremes)
    out["jacobi_column_extremes"] = columns
    g = {**jacobi_extreme_singular_values.__globals__, "jacobi_column_extremes": columns}
    clone = types.FunctionType(jacobi_extreme_singular_values.__code__, g,
                               "jacobi_extreme_singular_values")
    clone.__qualname__ = ("jacobi_extreme_singular_values_"
                          f"{kernel_digest(jacobi_extreme_singular_values, g)}")
    clone.__module__ = jacobi_extreme_singular_values.__module__
    svals = jit(clone)
    out["jacobi_extreme_singular_values"] = svals
    g = {**jacobi_condition.__globals__, "jacobi_extreme_singular_values": svals}
    clone = types.FunctionType(jacobi_condition.__code__, g, "jacobi_condition")
    clone.__qualname__, clone.__module__ = "jacobi_condition", jacobi_condition.__module__
    out["jacobi_condition"] = jit(clone)
    return SimpleNamespace(backend="numba", **out)


# ----------------------------------------------------------------------------- controller
class ClusterController:
    """Cluster-space PID controller with feed-forward, limits and a singularity guard.

    See the module docstring for the exact order of operations in a tick.

    Parameters
    ----------
    cluster : Cluster
        The cluster definition (``clusterspace.cluster("triangle3")``).
    gains : Gains
        Per-variable gains; variables without a gain are uncontrolled.
    feedforward : bool
        Add the desired cluster velocity ``dC_des`` to the command of controlled variables.
        The paper's P law had none (``False`` reproduces it); with it, tracking a moving
        setpoint needs no steady error.
    limits : CommandLimits
        Command bounds (default: 1 m/s per robot).
    condition_limit : float
        Condition number of J^-1 above which the guard scales the command down.
    inverse : str or InverseStrategy
        ``"exact"`` (analytic J^-1) or any registered name / strategy object.
    jacobian_every : int
        Re-evaluate J^-1 every this many ticks, hold it in between (dual rate, Sec. VIII-C).
    extra_terms : sequence of callables
        Terms added in cluster space (plain callables or :func:`cluster_term`) or in robot
        space (:func:`robot_term`); each receives a :class:`TermContext`.
    uncontrolled : iterable of str
        Variables forced uncontrolled even if a gain names them (for example the relative
        orientations of differential-drive robots; see
        :func:`clusterspace.models.robots.uncontrollable_variables`).
    backend : {"auto", "numba", "numpy"}
        Which law kernels run (:func:`law_kernels`): the same functions, compiled by numba
        (``"auto"`` when numba is installed) or plain numpy. The results agree to rounding.

    Attributes
    ----------
    law : ndarray, shape (8, N)
        The law's per-variable constants, one row per name of :data:`LAW_ROWS` (angle mask,
        controlled mask, feed-forward mask, kp, kd, ki, integral bound ``i_limit / ki``,
        cluster-rate bound), read-only: the controller is fixed at construction (build a new
        one to change gains).
    kp, kd, ki : ndarray, shape (N,)
        The gains in cluster-vector order (0 on uncontrolled variables): rows of ``law``.
    controlled : ndarray of bool, shape (N,)
        Which variables are controlled, read-only.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> cl = cs.cluster("triangle3")
    >>> ctrl = ClusterController(cl, gains=Gains(kp={"xc": 1.0}), limits=CommandLimits())
    >>> C = np.array([0, 0, 0, 0, 0, 0, 10, 10, np.pi / 2])
    >>> C_des = C.copy(); C_des[0] = 5.0          # 5 m east: saturates at 1 m/s
    >>> dR, state, info = ctrl.step(ctrl.initial_state(), C, C_des, np.zeros(9), 0.1)
    >>> dR.reshape(3, 3)[:, 0].round(3).tolist(), info.saturated
    ([1.0, 1.0, 1.0], True)
    """

    def __init__(
        self,
        cluster: Cluster,
        gains: Gains | None = None,
        *,
        feedforward: bool = True,
        limits: CommandLimits | None = None,
        condition_limit: float = 1e3,
        inverse: str | InverseStrategy = "exact",
        jacobian_every: int = 1,
        extra_terms: Sequence[Callable[[TermContext], ArrayLike]] = (),
        uncontrolled: Iterable[str] = (),
        backend: str = "auto",
    ) -> None:
        self.cluster = cluster
        self.gains = gains if gains is not None else Gains()
        self.feedforward = bool(feedforward)
        self.limits = limits if limits is not None else CommandLimits()
        if not (condition_limit > 1 and math.isfinite(condition_limit)):
            raise ValueError(
                f"condition_limit: expected a finite number > 1, got {condition_limit!r}"
            )
        self.condition_limit = float(condition_limit)
        if isinstance(inverse, str):
            try:
                self.inverse: InverseStrategy = INVERSE_STRATEGIES[inverse]()
            except KeyError:
                raise ValueError(
                    f"inverse: unknown strategy {inverse!r}; expected one of "
                    f"{sorted(INVERSE_STRATEGIES)}"
                ) from None
        elif isinstance(inverse, InverseStrategy):
            self.inverse = inverse
        else:
            raise ValueError(f"inverse: expected a strategy name or object, got {inverse!r}")
        if not (isinstance(jacobian_every, int) and jacobian_every >= 1):
            raise ValueError(f"jacobian_every: expected an integer >= 1, got {jacobian_every!r}")
        self.jacobian_every = jacobian_every
        terms = []
        for i, t in enumerate(extra_terms):
            if isinstance(t, ExtraTerm):
                terms.append(t)
            elif callable(t):
                terms.append(ExtraTerm(t, getattr(t, "space", "cluster")))
            else:
                raise ValueError(f"extra_terms[{i}]: expected a callable, got {t!r}")
        self.cluster_terms = tuple(t for t in terms if t.space == "cluster")
        self.robot_terms = tuple(t for t in terms if t.space == "robot")

        N = getattr(cluster, "cluster_size", cluster.size)  # > size for a redundant cluster
        kp, kd, ki = self.gains.arrays(cluster)
        free = {cluster.index(nm) for nm in uncontrolled}
        named = set(self.gains.controlled(cluster))
        controlled = np.array(
            [(v in named) and (j not in free) for j, v in enumerate(cluster.cluster_vars)]
        )
        for arr in (kp, kd, ki):
            arr[~controlled] = 0.0
        if self.gains.d_filter_s < 0:
            raise ValueError(f"gains.d_filter_s: expected >= 0, got {self.gains.d_filter_s}")
        i_limit = _per_variable(cluster, self.gains.i_limit, "gains.i_limit", math.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            i_bound = np.where(ki > 0, i_limit / np.where(ki > 0, ki, 1.0), math.inf)
        rate = _per_variable(cluster, dict(self.limits.cluster_rate), "limits.cluster_rate",
                             math.inf)
        ff = controlled if self.feedforward else np.zeros(N, bool)
        #: the law's per-variable constants, one row each (LAW_ROWS), read-only
        self.law = np.array([cluster.angle_mask, controlled, ff, kp, kd, ki, i_bound, rate],
                            dtype=float)
        self.law.setflags(write=False)
        self.kp, self.kd, self.ki = self.law[KP], self.law[KD], self.law[KI]
        self.controlled = controlled
        self.controlled.setflags(write=False)
        # what each entry of a robot's block of the robot vector is (1 translation, 0 rotation)
        blocks = cluster.robot_angle_mask.reshape(cluster.n, cluster.m)
        if (blocks != blocks[0]).any():
            raise ValueError(f"cluster {cluster.name!r}: expected the same variables per robot")
        self._layout = (~blocks[0]).astype(np.int64)
        self._speed = math.inf if self.limits.robot_speed is None else self.limits.robot_speed
        turn = self.limits.robot_turn_rate
        self._turn_rate = math.inf if turn is None else turn
        self._rate_limited = bool(np.isfinite(rate).any())
        self._zeros = np.zeros(N)
        self._zeros.setflags(write=False)
        self._shape = (N,)
        self._kernels = law_kernels(backend)
        self.backend: str = self._kernels.backend
        """Which law kernels run: ``"numba"`` (compiled) or ``"numpy"``."""
        # the constants of the fused tick, indexed by D_FILTER, SPEED, TURN_RATE,
        # CONDITION_LIMIT
        self._config = np.array([self.gains.d_filter_s, self._speed, self._turn_rate,
                                 self.condition_limit])
        # The whole tick as one compiled call (control_tick) where it applies: the exact
        # closed-form J^-1 of a small generated cluster and no extra terms. Otherwise the
        # steps run one by one (any strategy, operator J^-1, extra terms).
        self._tick = None
        if (self.backend == "numba" and not terms and type(self.inverse) is ExactInverse
                and N <= self.inverse.dense_limit):
            self._tick = compiled_tick(cluster)
        self._no_matrix = np.zeros((N, N))  # what the fused tick reads when J^-1 is evaluated
        self._square = (N, N)
        self._out_shape, self._out_shape_held = (N + 5, N), (5, N)
        # the state the fused tick returned last: the next tick takes it without checks
        self._last_fused: ControllerState | None = None
        self._zeros_in = np.zeros(N)  # writable zeros: numba types read-only arrays apart
        self._zero_dR = np.zeros(cluster.size)
        # a redundant cluster's setpoints go onto its consistent shapes before the law
        self._project = getattr(cluster, "project_setpoint", None)
        # without extra terms, a tick that is not one compiled call runs the compiled _into
        # law kernels step by step (_step_into)
        self._into = self.backend == "numba" and not terms and self._tick is None
        self._work = np.empty((2, N))  # its raw and rate-limited command (work rows)
        if self.backend == "numba":
            self._warm_up()

    @property
    def fused(self) -> bool:
        """Whether a tick is one compiled call (:func:`control_tick`)."""
        return self._tick is not None

    def _warm_up(self) -> None:
        """Run each compiled kernel once on this controller's types, so that numba compiles
        (or loads from its cache) now, not in the servo loop's first tick."""
        k, z = self._kernels, self._zeros
        _, e, u, _, i_next = k.cluster_law(self.law, z, z, z, z, z, z, 0.1, 0.0, True)
        k.cluster_rate_limit(self.law, u)
        k.singularity_guard(u, True, 1.0, 1.0)
        k.robot_limits_and_windup(self.law, np.zeros(self.cluster.size), u, u, e, z, i_next,
                                  self._layout, 1.0, 1.0, 1.0, False, False)
        if self._into:
            C = np.ones(self._shape[0])
            rows = np.empty((6, C.size))
            z = self._zeros_in
            k.cluster_law_into(self.law, C, C, z, z, z, z, 0.1, 0.0, True, *rows[:4])
            k.cluster_rate_limit_into(self.law, rows[1], rows[4])
            dR = np.zeros(self.cluster.size)
            k.singularity_guard_into(dR, True, 1.0, 1.0)
            k.robot_limits_and_windup_into(self.law, dR, rows[4], rows[1], rows[0], z, rows[3],
                                           self._layout, 1.0, 1.0, 1.0, False, False, rows[5])
        if self._tick is not None:
            state = self.initial_state()
            C = np.ones(self.cluster.size)
            for _ in range(2):  # without, then with, derivative history
                _, state, _ = self.step(state, C, C, None, 0.1)
            self._tick(self.law, self._config, C, C, C, C, C, C, True, 0.1, self._no_matrix,
                       1.0, False, self._layout, np.empty((5, self.cluster.size)))

    # ------------------------------------------------------------------ state
    @property
    def controlled_vars(self) -> tuple[str, ...]:
        """Names of the controlled variables, in cluster-vector order."""
        names = self.cluster.cluster_vars
        return tuple(v for v, c in zip(names, self.controlled, strict=True) if c)

    def initial_state(self) -> ControllerState:
        """A fresh state: zero integral, no derivative history, no held J^-1."""
        N = self._shape[0]
        return ControllerState(0, np.zeros(N), None, np.zeros(N))

    def reset(self, state: ControllerState) -> ControllerState:
        """Clear integral and derivative history (for example after a hold), keep the tick."""
        return replace(self.initial_state(), tick=state.tick)

    # ------------------------------------------------------------------ tick
    def _check(self, value: ArrayLike, name: str) -> NDArray[np.float64]:
        # an (N,) float64 array (what the servo loop passes) needs no conversion
        if type(value) is np.ndarray and _f64(value) and value.shape == self._shape:
            return value
        arr = np.asarray(value, dtype=float)
        if arr.shape != self._shape:
            raise ValueError(f"{name}: expected shape ({self._shape[0]},), got {arr.shape}")
        return arr

    def step(
        self,
        state: ControllerState,
        C_hat: ArrayLike,
        C_des: ArrayLike,
        dC_des: ArrayLike | None,
        dt: float,
    ) -> tuple[NDArray[np.float64], ControllerState, StepInfo]:
        """One servo tick (the steps of the module docstring, in order).

        Parameters
        ----------
        state : ControllerState
            From :meth:`initial_state` or the previous call.
        C_hat : array_like, shape (N,)
            Estimated cluster pose, ``cluster.forward(R_hat)``. NaN/inf means "no input".
        C_des, dC_des : array_like, shape (N,)
            Desired cluster pose and velocity (``dC_des=None`` means zero).
        dt : float
            Servo period, s (> 0).

        Returns
        -------
        dR_cmd : ndarray, shape (N,)
            World-frame robot velocities ``(xdot1, ydot1, thdot1, ...)``: bounded, finite.
        state : ControllerState
            The new state.
        info : StepInfo
            Command in cluster space, condition number, saturation and guard flags.
        """
        if (self._tick is not None and type(C_hat) is type(C_des) is np.ndarray
                and C_hat.shape == C_des.shape == self._shape
                and (C_hat.dtype is _F64 or _f64(C_hat)) and (C_des.dtype is _F64 or _f64(C_des))
                and (dC_des is None or (type(dC_des) is np.ndarray and dC_des.shape == self._shape
                                        and (dC_des.dtype is _F64 or _f64(dC_des))))
                and 0 < dt < math.inf):
            # the servo loop's case: (N,) float64 arrays in, everything else in one call
            return self._step_fused(state, C_hat, C_des, dC_des, dt)
        if self._into:
            into = self._step_into(state, C_hat, C_des, dC_des, dt)
            if into is not None:
                return into
        k = self._kernels
        # 1. input check (a controller that loses its inputs commands zero velocity)
        C_hat, C_des = self._check(C_hat, "C_hat"), self._check(C_des, "C_des")
        dC_des = self._zeros if dC_des is None else self._check(dC_des, "dC_des")
        if self._project is not None:
            C_des, dC_des = self._project(C_des, dC_des)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: expected a positive finite period, got {dt!r}")
        tick = state.tick + 1
        if not np.isfinite(dC_des).all():
            dC_des = self._zeros
        # 1. (continued) NaN/inf in C_hat or C_des is "no input", checked inside cluster_law;
        # 2-3. wrapped error, PID law with feed-forward
        has_prev = state.e_prev is not None
        e_prev = self._check(state.e_prev, "state.e_prev") if has_prev else self._zeros
        de_prev = self._check(state.de_filtered, "state.de_filtered")
        integral = self._check(state.integral, "state.integral")
        ok, e, u, de_f, i_next = k.cluster_law(self.law, C_hat, C_des, dC_des, e_prev, de_prev,
                                               integral, dt, self.gains.d_filter_s, has_prev)
        if not ok:
            return self._no_input(state, tick)
        # 4. cluster-space extra terms
        ctx = None
        if self.cluster_terms or self.robot_terms:
            ctx = TermContext(self.cluster, C_hat, C_des, dC_des, e, dt, tick)
            for term in self.cluster_terms:
                u = u + self._term_value(term, ctx)
        # 5. cluster-rate saturation
        u_sat, saturated = k.cluster_rate_limit(self.law, u) if self._rate_limited else (u, False)
        # 6. J^-1 through the inverse strategy, held for jacobian_every ticks (dual rate)
        Ji, kappa = state.inverse_jacobian, state.condition
        if Ji is None or (tick - 1) % self.jacobian_every == 0:
            Ji, kappa = self.inverse.evaluate(self.cluster, C_hat)
        # 7. singularity guard
        dR, guard, reason, scale = self._inverse_with_guard(Ji, kappa, u_sat)
        reason = REASONS[reason]
        # 8. robot-space extra terms
        for term in self.robot_terms:
            dR = dR + self._term_value(term, ctx)
        # 9-10. robot speed and turn-rate limits (one factor), anti-windup
        dR, dC_cmd, integral, scale, saturated, finite = k.robot_limits_and_windup(
            self.law, dR, u_sat, u, e, integral, i_next, self._layout, self._speed,
            self._turn_rate, scale, saturated, guard)
        if not finite:  # never NaN or inf (overflow in J^-1 u, or a robot term)
            guard, reason = True, reason or "singular"
        new = _frozen(ControllerState, _STATE_FIELDS, tick, integral, e, de_f, Ji, kappa)
        info = _frozen(StepInfo, _INFO_FIELDS, dC_cmd, e, kappa, saturated, guard, scale, reason)
        return dR, new, info

    def _step_fused(
        self,
        state: ControllerState,
        C_hat: NDArray[np.float64],
        C_des: NDArray[np.float64],
        dC_des: NDArray[np.float64] | None,
        dt: float,
    ) -> tuple[NDArray[np.float64], ControllerState, StepInfo]:
        """:meth:`step` as one compiled call (:func:`control_tick`), inputs already checked.

        The results are rows of one array made fresh each tick, so states and infos handed
        out earlier never change (``ControllerState`` stays immutable in effect).
        """
        tick = state.tick + 1
        if state is self._last_fused:
            # the state this path returned last (the servo loop's case): its arrays are rows
            # of the last tick's output, (N,) float64 already, and its J^-1 a dense matrix
            e_prev, de_prev, integral = state.e_prev, state.de_filtered, state.integral
            has_prev = True
            Ji = state.inverse_jacobian
        else:
            e_prev, de_prev, integral = state.e_prev, state.de_filtered, state.integral
            has_prev = e_prev is not None
            if not has_prev:
                e_prev = self._zeros_in
            # one check of the state's arrays
            if not (type(e_prev) is type(de_prev) is type(integral) is np.ndarray
                    and _f64(e_prev) and _f64(de_prev) and _f64(integral)
                    and e_prev.shape == de_prev.shape == integral.shape == self._shape):
                e_prev = self._check(e_prev, "state.e_prev")
                de_prev = self._check(de_prev, "state.de_filtered")
                integral = self._check(integral, "state.integral")
            Ji = state.inverse_jacobian
            if (Ji is not None and (tick - 1) % self.jacobian_every
                    and not (type(Ji) is np.ndarray and _f64(Ji) and Ji.shape == self._square)):
                Ji = np.array(Ji, dtype=float)  # a held J^-1 given as anything array-like
        evaluate = Ji is None or (tick - 1) % self.jacobian_every == 0
        if evaluate:
            out = np.empty(self._out_shape)
            Ji = self._no_matrix
        else:
            out = np.empty(self._out_shape_held)
        reason, kappa, scale, saturated, guard = self._tick(
            self.law, self._config, C_hat, C_des, self._zeros_in if dC_des is None else dC_des,
            e_prev, de_prev, integral, has_prev, float(dt), Ji, state.condition, evaluate,
            self._layout, out)
        if reason == NO_INPUT:
            self._last_fused = None
            return self._no_input(state, tick)
        if evaluate:
            Ji = out[5:] if kappa < math.inf else None
        row = out.__getitem__
        dR, e = row(0), row(2)
        new = _new(ControllerState)
        new.__dict__.update(tick=tick, integral=row(4), e_prev=e, de_filtered=row(3),
                            inverse_jacobian=Ji, condition=kappa)
        info = _new(StepInfo)
        info.__dict__.update(dC_cmd=row(1), error=e, condition=kappa, saturated=saturated,
                             guard_active=guard, scale=scale, reason=REASONS[reason])
        self._last_fused = new
        return dR, new, info

    def _step_into(
        self,
        state: ControllerState,
        C_hat: Any,
        C_des: Any,
        dC_des: Any,
        dt: float,
    ) -> tuple[NDArray[np.float64], ControllerState, StepInfo] | None:
        """:meth:`step` without extra terms on the compiled ``_into`` law kernels (a large
        cluster's tick, where J^-1 is an operator): the steps of the reference path in its
        order, each writing into rows of one array made per tick (and two work rows of the
        controller's) instead of the dozen arrays the reference kernels make (the same
        operations on each element, so the same values).

        None where the inputs are not the servo loop's (``(N,)`` float64 contiguous writable
        arrays, a positive finite ``dt``): the reference path then checks and runs them.
        """
        shape = self._shape
        e_prev, de_prev, integral = state.e_prev, state.de_filtered, state.integral
        has_prev = e_prev is not None
        if not has_prev:
            e_prev = self._zeros_in
        if dC_des is None:
            dC_des = self._zeros_in
        for a in (C_hat, C_des, dC_des, e_prev, de_prev, integral):
            # numba compiles one specialisation per layout and writability: only the one type
            # here (anything else takes the reference path, which converts it)
            if not (type(a) is np.ndarray and a.shape == shape and (a.dtype is _F64 or _f64(a))
                    and a.flags.c_contiguous and a.flags.writeable):
                return None
        if not (0 < dt < math.inf):
            return None
        k = self._kernels
        if self._project is not None:
            C_des, dC_des = (np.ascontiguousarray(a, dtype=float)
                             for a in self._project(C_des, dC_des))
            if not (C_des.flags.writeable and dC_des.flags.writeable):
                C_des, dC_des = C_des.copy(), dC_des.copy()
        tick = state.tick + 1
        # NaN or inf makes the sum non-finite (a finite sum that overflows is checked in full)
        if not math.isfinite(dC_des.sum()) and not np.isfinite(dC_des).all():
            dC_des = self._zeros_in
        # rows: e, de_filtered, integral, dC_cmd (made fresh each tick: the states and infos
        # handed out earlier never change); the raw and the rate-limited command, handed out
        # to no one, in the controller's own work rows
        e, de_f, i_next, dC_cmd = np.empty((4, shape[0]))
        u, u_sat = self._work
        # 1-3. input check, wrapped error, PID law with feed-forward
        if not k.cluster_law_into(self.law, C_hat, C_des, dC_des, e_prev, de_prev, integral,
                                  dt, self.gains.d_filter_s, has_prev, e, u, de_f, i_next):
            return self._no_input(state, tick)
        # 5. cluster-rate saturation
        saturated = False
        if self._rate_limited:
            saturated = k.cluster_rate_limit_into(self.law, u, u_sat)
        else:
            u_sat = u
        # 6. J^-1 through the inverse strategy, held for jacobian_every ticks (dual rate)
        Ji, kappa = state.inverse_jacobian, state.condition
        if Ji is None or (tick - 1) % self.jacobian_every == 0:
            Ji, kappa = self.inverse.evaluate(self.cluster, C_hat)
        # 7. singularity guard, in place on a copy of J^-1 u (an operator may hand out a
        # buffer of its own)
        dR = np.empty(self.cluster.size)
        usable = False
        if Ji is not None:
            try:
                dR[:] = Ji @ u_sat
                usable = True
            except SingularConfigurationError:
                pass
        limit = math.inf if getattr(self.inverse, "bounded", False) else self.condition_limit
        guard, reason, scale = k.singularity_guard_into(dR, usable, float(kappa), limit)
        # 9-10. robot speed and turn-rate limits (one factor), anti-windup
        scale, saturated, finite = k.robot_limits_and_windup_into(
            self.law, dR, u_sat, u, e, integral, i_next, self._layout, self._speed,
            self._turn_rate, scale, saturated, guard, dC_cmd)
        if not finite:  # never NaN or inf (overflow in J^-1 u)
            guard = True
            if reason == OK:
                reason = SINGULAR
        new = _frozen(ControllerState, _STATE_FIELDS, tick, i_next, e, de_f, Ji, kappa)
        info = _frozen(StepInfo, _INFO_FIELDS, dC_cmd, e, kappa, saturated, guard, scale,
                       REASONS[reason])
        return dR, new, info

    def _no_input(self, state: ControllerState, tick: int) -> tuple:
        """Zero command; forget the derivative history and the held J^-1, keep the integral."""
        zeros = np.zeros(self._shape[0])
        new = ControllerState(tick, state.integral, None, zeros)
        return (self._zero_dR.copy(), new,
                StepInfo(zeros, zeros, math.inf, False, False, 0.0, "no input"))

    def _inverse_with_guard(
        self, Ji: Any, kappa: float, u: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool, int, float]:
        """``(dR, guard, reason, scale)``: ``dR = J^-1 u``, faded out above condition_limit."""
        dR = self._zero_dR
        if Ji is not None:
            try:
                dR = np.asarray(Ji @ u, dtype=float)
            except SingularConfigurationError:
                Ji = None
        # a strategy that bounds its own gains (``bounded = True``, e.g. "dls") needs no fade
        limit = math.inf if getattr(self.inverse, "bounded", False) else self.condition_limit
        return self._kernels.singularity_guard(dR, Ji is not None, float(kappa), limit)

    def _term_value(self, term: ExtraTerm, ctx: TermContext) -> NDArray[np.float64]:
        v = np.asarray(term(ctx), dtype=float)
        if v.shape != (self.cluster.size,):
            raise ValueError(
                f"extra term {term.fn!r}: expected shape ({self.cluster.size},), got {v.shape}"
            )
        # a misbehaving term must not poison the command
        return np.where(np.isfinite(v), v, 0.0)

    def describe(self) -> dict[str, Any]:
        """The configuration as plain data (for logs and ``metrics.json``)."""
        names = self.cluster.cluster_vars
        return {
            "controlled": list(self.controlled_vars),
            "kp": {nm: float(k) for nm, k in zip(names, self.kp, strict=True) if k},
            "kd": {nm: float(k) for nm, k in zip(names, self.kd, strict=True) if k},
            "ki": {nm: float(k) for nm, k in zip(names, self.ki, strict=True) if k},
            "feedforward": self.feedforward,
            "robot_speed": self.limits.robot_speed,
            "robot_turn_rate": self.limits.robot_turn_rate,
            "cluster_rate": dict(self.limits.cluster_rate),
            "condition_limit": self.condition_limit,
            "inverse": self.inverse.name,
            "jacobian_every": self.jacobian_every,
            "backend": self.backend,
        }
