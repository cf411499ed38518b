"""What one servo tick records, and a whole run as arrays.

:class:`TickRecord` is what :meth:`clusterspace.sim.Session.step` returns; :class:`Recording`
stacks them into arrays for metrics, CSV, MCAP and plots. Everything is ENU, SI, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Recording", "TickRecord"]


@dataclass(frozen=True)
class TickRecord:
    """One servo tick of a :class:`~clusterspace.sim.Session`.

    Attributes
    ----------
    t : float
        Time of the tick, s.
    R_true : ndarray (N,) or None
        True robot poses at ``t`` (None when the plant cannot know them: real robots).
    R_hat : ndarray (N,) or None
        Estimated robot poses (None before every robot has been seen).
    C_hat : ndarray (N,) or None
        ``KIN(R_hat)``, what the controller acted on.
    C_true : ndarray (N,) or None
        ``KIN(R_true)`` (a property, evaluated on first use: the loop does not pay for it).
    C_des, dC_des : ndarray (N,)
        Desired cluster pose and velocity at ``t``.
    dR_cmd : ndarray (N,)
        Robot-space velocity command (world-frame xdot, ydot, thdot per robot) after limits;
        zero while held.
    commands : ndarray (n, k)
        What was sent to the robots (``(v, omega)`` per differential-drive robot,
        ``(xdot, ydot, thdot)`` per holonomic robot).
    condition : float
        Condition number of J^-1 at ``C_hat`` (nan when not evaluated).
    held : bool
        True when the commands were forced to zero this tick.
    reason : str
        Why they were held (``""`` when not held): the latched :meth:`Session.hold` reason, or
        ``"no fresh input: <why>"`` when the estimator finds its estimate unfit (naming the
        robot: a stale input, a position uncertainty over the fused estimator's bound).
    compute_time : float
        Wall time of the control computation of this tick (estimate, KIN, law, J^-1, limits,
        adapters), s.
    saturated : bool
        True when a limit clipped the command.
    """

    t: float
    R_true: NDArray[np.float64] | None
    R_hat: NDArray[np.float64] | None
    C_hat: NDArray[np.float64] | None
    C_des: NDArray[np.float64]
    dC_des: NDArray[np.float64]
    dR_cmd: NDArray[np.float64]
    commands: NDArray[np.float64]
    condition: float
    held: bool
    reason: str
    compute_time: float = 0.0
    saturated: bool = False
    cluster: Any = field(default=None, repr=False, compare=False)
    """The cluster definition (for :attr:`C_true`)."""

    @classmethod
    def _of(cls, *values: Any) -> TickRecord:
        """The servo loop's constructor: every field's value, in field order, already checked.

        Same record as ``TickRecord(*values)``, built without the frozen dataclass's
        per-field ``object.__setattr__`` calls (a sizeable share of a tick's bookkeeping).
        """
        rec = object.__new__(cls)
        rec.__dict__.update(zip(_FIELDS, values, strict=True))
        return rec

    @property
    def C_true(self) -> NDArray[np.float64] | None:
        """``KIN(R_true)``, or None without true poses (or at a singular configuration)."""
        cache = self.__dict__.get("_C_true", False)
        if cache is False:
            cache = _forward_or_none(self.cluster, self.R_true)
            object.__setattr__(self, "_C_true", cache)
        return cache


_FIELDS = tuple(f.name for f in fields(TickRecord))


def _forward_or_none(cluster: Any, R: NDArray | None) -> NDArray[np.float64] | None:
    if R is None or cluster is None or not np.isfinite(R).all():
        return None
    try:
        return cluster.forward(R)
    except ValueError:  # SingularConfigurationError
        return None


def _true_cluster(ticks: list[TickRecord], size: int) -> NDArray[np.float64]:
    """KIN of every tick's true poses, in one batched call where possible."""
    R = _stack([r.R_true for r in ticks], size)
    out = np.full_like(R, np.nan)
    cl = ticks[0].cluster
    ok = np.isfinite(R).all(axis=1)
    if cl is None or not ok.any():
        return out
    try:
        out[ok] = cl.forward(R[ok])
    except ValueError:
        for i in np.flatnonzero(ok):
            c = _forward_or_none(cl, R[i])
            if c is not None:
                out[i] = c
    return out


def _stack(rows: list, size: int) -> NDArray[np.float64]:
    """Rows of length ``size`` as a matrix; None rows are NaN."""
    out = np.full((len(rows), size), np.nan)
    have = [i for i, r in enumerate(rows) if r is not None]
    if have:
        # one conversion of the whole list (a row-by-row copy costs ~1 us a row)
        out[have] = np.array([rows[i] for i in have], dtype=float).reshape(len(have), size)
    return out


def _stack_commands(ticks: list[TickRecord], k: tuple[int, ...]) -> NDArray[np.float64]:
    try:  # one conversion when every tick has the same (n, k) shape, as a session's do
        return np.array([r.commands for r in ticks], dtype=float).reshape(len(ticks), *k)
    except ValueError:
        return np.stack([np.asarray(r.commands, float).reshape(k) for r in ticks])


@dataclass
class Recording:
    """A run as arrays (rows are ticks). Missing values (no estimate yet) are NaN."""

    t: NDArray[np.float64]
    R_true: NDArray[np.float64]
    R_hat: NDArray[np.float64]
    C_true: NDArray[np.float64]
    C_hat: NDArray[np.float64]
    C_des: NDArray[np.float64]
    dC_des: NDArray[np.float64]
    dR_cmd: NDArray[np.float64]
    commands: NDArray[np.float64]
    condition: NDArray[np.float64]
    held: NDArray[np.bool_]
    reasons: list[str] = field(default_factory=list)
    compute_time: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    saturated: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))

    @classmethod
    def from_ticks(cls, ticks: list[TickRecord], size: int) -> Recording:
        """Stack tick records (``size`` = length of the robot/cluster vectors)."""
        if not ticks:
            raise ValueError("ticks: expected at least one tick record")
        k = ticks[0].commands.shape
        return cls(
            t=np.array([r.t for r in ticks]),
            R_true=_stack([r.R_true for r in ticks], size),
            R_hat=_stack([r.R_hat for r in ticks], size),
            C_true=_true_cluster(ticks, size),
            C_hat=_stack([r.C_hat for r in ticks], size),
            C_des=_stack([r.C_des for r in ticks], size),
            dC_des=_stack([r.dC_des for r in ticks], size),
            dR_cmd=_stack([r.dR_cmd for r in ticks], size),
            commands=_stack_commands(ticks, k),
            condition=np.array([r.condition for r in ticks]),
            held=np.array([r.held for r in ticks]),
            reasons=[r.reason for r in ticks],
            compute_time=np.array([r.compute_time for r in ticks]),
            saturated=np.array([r.saturated for r in ticks]),
        )

    def __len__(self) -> int:
        return len(self.t)
