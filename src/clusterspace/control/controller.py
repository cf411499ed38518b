"""The cluster-space controller: law, inverse Jacobian, guards and limits (paper Fig. 2).

One servo tick of :class:`ClusterController` does, in order:

1. **Input check.** ``C_hat``, ``C_des`` and ``dC_des`` must have shape ``(N,)``. If any value
   of ``C_hat`` or ``C_des`` is NaN or inf (an estimator that has lost its inputs, a robot not
   yet seen), the command is zero velocity and ``info.reason == "no input"``.
2. **Error.** ``e = C_des - C_hat``; angle variables (``cluster.angle_mask``) are wrapped to
   [-pi, pi], so a setpoint of 179 deg reached from -179 deg is a 2 deg error, not 358 deg.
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

The controller is an object with explicit state (python-control / Drake style): it holds only
its configuration; everything that changes from tick to tick is in :class:`ControllerState`,
passed in and returned by :meth:`ClusterController.step`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import FLOAT64 as _F64
from clusterspace.base import SingularConfigurationError
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "INVERSE_STRATEGIES",
    "ClusterController",
    "CommandLimits",
    "ControllerState",
    "ExactInverse",
    "ExtraTerm",
    "Gains",
    "InverseStrategy",
    "StepInfo",
    "TermContext",
    "cluster_term",
    "register_inverse",
    "robot_term",
]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _sign(x: float) -> int:
    """``numpy.sign`` of a finite float."""
    return (x > 0.0) - (x < 0.0)


def _per_variable(
    cluster: Cluster, values: Mapping[str, float] | float | None, what: str, default: float
) -> NDArray[np.float64]:
    """Resolve a {name: value} mapping (or one value for all) to a cluster-ordered array."""
    out = np.full(cluster.size, default, dtype=float)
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
        Integral of the (wrapped) error, per variable.
    e_prev : ndarray or None
        Last error (for the derivative); ``None`` after a reset or lost input.
    de_filtered : ndarray, shape (N,)
        Low-pass filtered error derivative.
    inverse_jacobian : ndarray or None
        Held J^-1 (dual rate); ``None`` when it must be re-evaluated.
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


def _wrap_error(x: float, inv_two_pi: float) -> float:
    """An angle error wrapped to [-pi, pi], as ``x - 2 pi round(x / 2 pi)`` on arrays.

    Python's ``round`` rounds half to even like numpy's; unlike numpy's it raises on inf and
    NaN, which must give NaN here (the controller then commands zero, reason "singular").
    """
    q = x * inv_two_pi
    if q - q != 0.0:
        return math.nan
    return x - _TWO_PI * round(q)


def _floats(v: Any) -> list[float]:
    """Plain floats of a state vector (an ndarray, or any sequence a caller built it from)."""
    return v.tolist() if type(v) is np.ndarray else [float(x) for x in v]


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

    ``evaluate`` returns the matrix ``M`` used as ``dR = M u`` at cluster pose ``C`` and the
    condition number the guard should see, or ``(None, inf)`` when no usable matrix exists.
    ``clusterspace.control.singularity`` adds a damped-least-squares strategy (``"dls"``) with
    :func:`register_inverse`.
    """

    name: str

    def evaluate(
        self, cluster: Cluster, C: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, float]: ...


class ExactInverse:
    """The analytic inverse Jacobian J^-1(C) (paper Eq. 11) and its 2-norm condition number.

    Examples
    --------
    >>> import numpy as np, clusterspace as cs
    >>> M, kappa = ExactInverse().evaluate(cs.cluster("line2"), np.array([0, 0, 0, 0, 0, 1.0]))
    >>> M.shape, bool(kappa < 10)
    ((6, 6), True)
    """

    name = "exact"

    def evaluate(
        self, cluster: Cluster, C: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, float]:
        Ji = _fast_inverse_jacobian(cluster, C)
        if Ji is None:
            return None, math.inf
        # 2-norm condition number from the singular values (largest first), on plain floats
        s = _singular_values(Ji).tolist()
        kappa = s[0] / s[-1] if s[-1] > 0 else math.inf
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


def _fast_inverse_jacobian(cluster: Cluster, C: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """J^-1(C) through the public API, or None at a singular configuration."""
    try:
        return cluster.inverse_jacobian(C)
    except SingularConfigurationError:
        return None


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

    Attributes
    ----------
    kp, kd, ki : ndarray, shape (N,)
        The gains in cluster-vector order (0 on uncontrolled variables), read-only: the
        controller is fixed at construction (build a new one to change gains).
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

        N = cluster.size
        self.kp, self.kd, self.ki = self.gains.arrays(cluster)
        free = {cluster.index(nm) for nm in uncontrolled}
        named = set(self.gains.controlled(cluster))
        self.controlled = np.array(
            [(v in named) and (j not in free) for j, v in enumerate(cluster.cluster_vars)]
        )
        for arr in (self.kp, self.kd, self.ki):
            arr[~self.controlled] = 0.0
        self._ff = self.controlled.astype(float) if self.feedforward else np.zeros(N)
        self._angles = cluster.angle_mask
        self._use_d = bool((self.kd > 0).any())
        self._use_i = bool((self.ki > 0).any())
        self._ilim = _per_variable(cluster, self.gains.i_limit, "gains.i_limit", math.inf)
        if self.gains.d_filter_s < 0:
            raise ValueError(f"gains.d_filter_s: expected >= 0, got {self.gains.d_filter_s}")
        self._rate = _per_variable(
            cluster, dict(self.limits.cluster_rate), "limits.cluster_rate", math.inf
        )
        self._use_rate = bool(np.isfinite(self._rate).any())
        # robot-vector layout: translational and rotational entries of each robot
        m = cluster.m
        rmask = cluster.robot_angle_mask.reshape(cluster.n, m)
        # (N, n) matrix summing each robot's squared translational entries
        self._trans_sum = np.zeros((N, cluster.n))
        for i in range(cluster.n):
            self._trans_sum[np.flatnonzero(~rmask[i]) + i * m, i] = 1.0
        self._rot_idx = np.concatenate([np.flatnonzero(rmask[i]) + i * m for i in range(cluster.n)])
        self._vmax2 = math.inf if self.limits.robot_speed is None else self.limits.robot_speed**2
        self._ctrl_f = self.controlled.astype(float)
        self._inv_two_pi = 1.0 / _TWO_PI
        with np.errstate(divide="ignore", invalid="ignore"):
            self._ibound = np.where(self.ki > 0, self._ilim / np.where(self.ki > 0, self.ki, 1.0),
                                    math.inf)
        # the same constants as plain floats for the per-tick arithmetic (see step)
        self._shape = (N,)
        self._zeros_list = [0.0] * N
        self._angle_idx = tuple(int(j) for j in np.flatnonzero(self._angles))
        # per variable: (angle?, controlled 0/1, feed-forward 0/1, kp)
        self._law = tuple(
            zip(
                self._angles.tolist(), self._ctrl_f.tolist(), self._ff.tolist(), self.kp.tolist(),
                strict=True,
            )
        )
        self._kd_list = self.kd.tolist()
        self._ki_list, self._ibound_list = self.ki.tolist(), self._ibound.tolist()
        self._rate_list = self._rate.tolist()
        self._trans_blocks = tuple(
            tuple(int(k) for k in np.flatnonzero(self._trans_sum[:, i])) for i in range(cluster.n)
        )
        self._rot_list = tuple(int(k) for k in self._rot_idx)
        # step() uses the float copies above: editing the arrays in place would silently do
        # nothing, so they are read-only (build a new controller to change gains)
        for arr in (self.kp, self.kd, self.ki, self.controlled):
            arr.setflags(write=False)

    # ------------------------------------------------------------------ state
    @property
    def controlled_vars(self) -> tuple[str, ...]:
        """Names of the controlled variables, in cluster-vector order."""
        names = self.cluster.cluster_vars
        return tuple(v for v, c in zip(names, self.controlled, strict=True) if c)

    def initial_state(self) -> ControllerState:
        """A fresh state: zero integral, no derivative history, no held J^-1."""
        N = self.cluster.size
        return ControllerState(0, np.zeros(N), None, np.zeros(N))

    def reset(self, state: ControllerState) -> ControllerState:
        """Clear integral and derivative history (for example after a hold), keep the tick."""
        return replace(self.initial_state(), tick=state.tick)

    # ------------------------------------------------------------------ tick
    def _check(self, value: ArrayLike, name: str) -> NDArray[np.float64]:
        # an (N,) float64 array (what the servo loop passes) needs no conversion
        if type(value) is np.ndarray and value.dtype is _F64 and value.shape == self._shape:
            return value
        arr = np.asarray(value, dtype=float)
        if arr.shape != self._shape:
            raise ValueError(f"{name}: expected shape ({self.cluster.size},), got {arr.shape}")
        return arr

    def step(
        self,
        state: ControllerState,
        C_hat: ArrayLike,
        C_des: ArrayLike,
        dC_des: ArrayLike | None,
        dt: float,
    ) -> tuple[NDArray[np.float64], ControllerState, StepInfo]:
        """One servo tick.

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
        # The per-variable arithmetic runs on plain Python floats: for the handful of variables
        # of a cluster, one numpy call on a tiny array costs more than the whole loop. Every
        # operation is the same IEEE operation the array form would do (same results); only
        # J^-1 u stays a numpy product.
        N = self.cluster.size
        C_hat = self._check(C_hat, "C_hat")
        C_des = self._check(C_des, "C_des")
        dC_des = None if dC_des is None else self._check(dC_des, "dC_des")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt: expected a positive finite period, got {dt!r}")
        tick = state.tick + 1
        ch, cd = C_hat.tolist(), C_des.tolist()
        # one sum checks every value (a sum of finite numbers of sane size is finite)
        total = sum(ch) + sum(cd)
        if total - total != 0.0:
            # A controller that loses its inputs commands zero velocity (and forgets history).
            zeros = np.zeros(N)
            new = ControllerState(tick, state.integral, None, zeros)
            return zeros, new, StepInfo(zeros, zeros, math.inf, False, False, 0.0, "no input")
        if dC_des is None:
            dd = self._zeros_list
        else:
            dd = dC_des.tolist()
            total = sum(dd)
            if total - total != 0.0:
                dd = self._zeros_list
                dC_des = None
        if dC_des is None:
            dC_des = np.zeros(N)

        # error and P law in one pass (one loop beats several comprehensions here)
        e: list[float] = []
        u: list[float] = []
        inv_two_pi = self._inv_two_pi
        for d, c, v, (is_angle, f, g, k) in zip(cd, ch, dd, self._law):  # noqa: B905 (checked)
            x = d - c
            if is_angle:
                # wrap angle errors to [-pi, pi] (as _wrap_error, inlined: the hot loop)
                q = x * inv_two_pi
                x = x - _TWO_PI * round(q) if q - q == 0.0 else math.nan
            x *= f  # 0 on uncontrolled variables
            e.append(x)
            u.append(g * v + k * x)  # feed-forward + kp e

        de_f = state.de_filtered
        if self._use_d:
            if state.e_prev is None:
                df = self._zeros_list
            else:
                de = [x - p for x, p in zip(e, _floats(state.e_prev))]  # noqa: B905
                for j in self._angle_idx:
                    de[j] = _wrap_error(de[j], self._inv_two_pi)
                tau = self.gains.d_filter_s
                alpha = dt / (tau + dt) if tau > 0 else 1.0
                df = [f + alpha * (d / dt - f) for d, f in zip(de, _floats(de_f))]  # noqa: B905
            de_f = np.array(df)
            u = [x + k * d for x, k, d in zip(u, self._kd_list, df)]  # noqa: B905
        integral = state.integral
        i_new = integral
        if self._use_i:
            il = _floats(integral)
            u = [x + k * i for x, k, i in zip(u, self._ki_list, il)]  # noqa: B905
            # bound |ki I| by i_limit (min(max()): numpy's clip for non-NaN values)
            i_list = [
                min(max(i + x * dt, -b), b)
                for i, x, b in zip(il, e, self._ibound_list)  # noqa: B905
            ]

        e_arr = np.array(e)
        ctx = None
        if self.cluster_terms or self.robot_terms:
            ctx = TermContext(self.cluster, C_hat, C_des, dC_des, e_arr, dt, tick)
            for term in self.cluster_terms:
                u = [x + t for x, t in zip(u, self._term_value(term, ctx).tolist())]  # noqa: B905

        u_raw = u
        saturated = False
        if self._use_rate:
            u = [min(max(x, -b), b) for x, b in zip(u, self._rate_list)]  # noqa: B905
            saturated = u != u_raw
        u_arr = np.array(u)

        # inverse Jacobian (dual rate: held between re-evaluations)
        Ji, kappa = state.inverse_jacobian, state.condition
        if Ji is None or (tick - 1) % self.jacobian_every == 0:
            Ji, kappa = self.inverse.evaluate(self.cluster, C_hat)
        guard = False
        reason = ""
        scale = 1.0
        if Ji is None:
            dR = np.zeros(N)
            guard, reason, scale = True, "singular", 0.0
        else:
            dR = Ji @ u_arr
            # A strategy that bounds its own gains (``bounded = True``, e.g. "dls") needs no fade.
            if kappa > self.condition_limit and not getattr(self.inverse, "bounded", False):
                scale = self.condition_limit / kappa
                dR *= scale
                guard, reason = True, "ill-conditioned"
        if ctx is not None:
            for term in self.robot_terms:
                dR = dR + self._term_value(term, ctx)

        # robot saturation: one factor for the whole vector keeps the cluster-space direction
        s = 1.0
        lim = self.limits
        d = dR.tolist()
        total = sum(d)
        if total - total != 0.0:
            # never NaN or inf (overflow in J^-1 u)
            dR = np.zeros(N)
            guard, reason, s = True, reason or "singular", 0.0
        else:
            if lim.robot_speed is not None:
                v2 = 0.0
                for idx in self._trans_blocks:
                    w = 0.0
                    for k in idx:
                        w += d[k] * d[k]
                    if w > v2:
                        v2 = w
                if v2 > self._vmax2:
                    if v2 == math.inf:  # a square overflowed: the same norm, without overflow
                        v2 = max(math.hypot(*[d[k] for k in idx]) for idx in self._trans_blocks)
                        s = lim.robot_speed / v2
                    else:
                        s = lim.robot_speed / math.sqrt(v2)
            if lim.robot_turn_rate is not None and self._rot_list:
                wmax = max(abs(d[k]) for k in self._rot_list)
                if wmax * s > lim.robot_turn_rate:
                    s = lim.robot_turn_rate / wmax
            if s < 1.0:
                dR *= s
                saturated = True
        scale *= s
        dC_cmd = u_arr * scale if scale != 1.0 else u_arr

        if self._use_i:
            if saturated or guard:
                # conditional integration: freeze variables whose command was cut while
                # pushing in the direction of their error (the integrator would only wind up)
                ur = u_raw
                i_list = [
                    i0 if (abs(c) < abs(r) - 1e-12 and _sign(x) == _sign(r)) else i1
                    for i0, i1, c, r, x in zip(  # noqa: B905
                        il, i_list, dC_cmd.tolist(), ur, e
                    )
                ]
            i_new = np.array(i_list)
        new = _frozen(ControllerState, _STATE_FIELDS, tick, i_new, e_arr, de_f, Ji, kappa)
        info = _frozen(
            StepInfo, _INFO_FIELDS, dC_cmd, e_arr, kappa, saturated, guard, scale, reason
        )
        return dR, new, info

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
        }
