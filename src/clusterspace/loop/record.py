"""What one servo tick records, and a whole run as arrays.

:class:`TickRecord` is what :meth:`clusterspace.loop.Session.step` returns; :class:`Recording`
stacks them into arrays for metrics, CSV, MCAP and plots. Everything is ENU, SI, radians.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Recording", "RecordingBuffer", "TickRecord"]


@dataclass(frozen=True)
class TickRecord:
    """One servo tick of a :class:`~clusterspace.loop.Session`.

    Attributes
    ----------
    t : float
        Time of the tick, s.
    R_true : ndarray (N,) or None
        True robot poses at ``t`` (None when the plant cannot know them: real robots).
    R_hat : ndarray (N,) or None
        Estimated robot poses (None before every robot has been seen).
    C_hat : ndarray (K,) or None
        ``KIN(R_hat)`` (``K = cluster.cluster_size``: ``N`` for a minimal cluster, more for a
        redundant one), what the controller acted on.
    C_true : ndarray (K,) or None
        ``KIN(R_true)`` (a property, evaluated on first use: the loop does not pay for it).
    C_des, dC_des : ndarray (K,)
        Desired cluster pose and velocity at ``t`` (a redundant cluster's projected onto
        consistent shapes).
    dR_cmd : ndarray (N,)
        Robot-space velocity command (world-frame xdot, ydot, thdot per robot) after limits;
        zero while held.
    commands : ndarray (n, k)
        What was sent to the robots (``(v, omega)`` per differential-drive robot,
        body-frame ``(vx, vy, omega)`` per holonomic robot: ``session.command_names``).
    condition : float
        Condition number of J^-1 at ``C_hat`` (nan when not evaluated).
    held : bool
        True when the commands were forced to zero this tick.
    reason : str
        Why they were held (``""`` when not held): the latched :meth:`Session.hold` reason;
        ``"no fresh input: <why>"`` when the estimator finds its estimate unfit (naming the
        robot: a stale input, a position uncertainty over the fused estimator's bound);
        ``"singular estimate"`` (KIN of the estimate undefined); ``"controller: no input"``
        (a non-finite desired state) or ``"controller: singular"`` (J^-1 undefined).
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


def _cluster_width(cl: Any, R: NDArray[np.float64]) -> int:
    """Length of ``cl``'s cluster vector (``R``'s row length without a cluster)."""
    return int(getattr(cl, "cluster_size", R.shape[1]))


def _true_cluster(R: NDArray[np.float64], cl: Any) -> NDArray[np.float64]:
    """KIN of every row of true poses ``R``, in one batched call where possible (NaN rows and
    singular configurations give NaN)."""
    out = np.full((len(R), _cluster_width(cl, R)), np.nan)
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


def _true_cluster_segments(R: NDArray[np.float64],
                           segments: list[tuple[int, Any]]) -> NDArray[np.float64]:
    """:func:`_true_cluster` of each run of rows that shares one cluster (``(first row,
    cluster)`` pairs in order: a membership change switches the cluster mid-run)."""
    if len(segments) == 1:
        return _true_cluster(R, segments[0][1])
    out = np.full((len(R), _cluster_width(segments[0][1], R)), np.nan)
    ends = [k for k, _ in segments[1:]] + [len(R)]
    for (k0, cl), k1 in zip(segments, ends, strict=True):
        out[k0:k1] = _true_cluster(R[k0:k1], cl)
    return out


def _segments(ticks: list) -> list[tuple[int, Any]]:
    """``(first row, cluster)`` of each run of ticks with the same record cluster."""
    out: list[tuple[int, Any]] = []
    for k, r in enumerate(ticks):
        if not out or r.cluster is not out[-1][1]:
            out.append((k, r.cluster))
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
        """Stack tick records (``size`` = length of the robot vectors; the cluster vectors'
        length is the first tick's ``C_des``'s, larger for a redundant cluster)."""
        if not ticks:
            raise ValueError("ticks: expected at least one tick record")
        k = ticks[0].commands.shape
        csize = len(ticks[0].C_des)
        R_true = _stack([r.R_true for r in ticks], size)
        return cls(
            t=np.array([r.t for r in ticks]),
            R_true=R_true,
            R_hat=_stack([r.R_hat for r in ticks], size),
            C_true=_true_cluster_segments(R_true, _segments(ticks)),
            C_hat=_stack([r.C_hat for r in ticks], csize),
            C_des=_stack([r.C_des for r in ticks], csize),
            dC_des=_stack([r.dC_des for r in ticks], csize),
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

    def thinned(self, max_rows: int) -> Recording:
        """Every k-th tick (k the smallest that leaves at most ``max_rows``, the last tick
        kept), for plots of long runs: their cost and memory stay bounded."""
        n = len(self)
        if n <= max_rows:
            return self
        step = math.ceil(n / max_rows)
        idx = np.unique(np.r_[np.arange(0, n, step), n - 1])
        take = {f.name: getattr(self, f.name) for f in fields(self)}
        out = {k: (v[idx] if isinstance(v, np.ndarray) and len(v) == n else v)
               for k, v in take.items()}
        if self.reasons:
            out["reasons"] = [self.reasons[i] for i in idx]
        return Recording(**out)

    def rows(self) -> Iterator[SimpleNamespace]:
        """One object per tick with the attributes of a :class:`TickRecord` (NaN for missing
        values), so that per-tick writers take a recording and a live run alike."""
        names = ("t", "R_true", "R_hat", "C_true", "C_hat", "C_des", "dC_des", "dR_cmd",
                 "commands", "condition", "held")
        cols = [getattr(self, n) for n in names]
        reasons = self.reasons or [""] * len(self)
        for k in range(len(self)):
            row = SimpleNamespace(**{n: c[k] for n, c in zip(names, cols, strict=True)})
            row.reason = reasons[k]
            yield row


class RecordingBuffer:
    """Tick records collected into preallocated arrays as a run goes.

    A long run keeps about ``8 * (8 * N + 2 * n * k + 5)`` bytes a tick (0.6 KB for three
    robots) instead of the tick objects themselves (several KB each). ``C_true`` is
    evaluated once, batched, by :meth:`recording`.

    Parameters
    ----------
    size : int
        Length of the robot vectors (``cluster.size``). The cluster vectors take the first
        tick's ``C_des``'s length (``cluster.cluster_size``: more than ``size`` for a
        redundant cluster).
    capacity : int
        Ticks to allocate for at first; the arrays double when full.

    Examples
    --------
    >>> from clusterspace.sim import build_session
    >>> session = build_session("paper-fig6")
    >>> buf = RecordingBuffer(session.cluster.size, capacity=4)
    >>> for _ in range(10):
    ...     buf.append(session.step())
    >>> len(buf.recording())
    10
    """

    _VECTORS = ("R_true", "R_hat", "C_hat", "C_des", "dC_des", "dR_cmd")
    _SCALARS = ("t", "condition", "compute_time")

    def __init__(self, size: int, capacity: int = 1024):
        self.size = int(size)
        self._n = 0
        self._cap = max(1, int(capacity))
        self._cluster: Any = None
        self._segments: list[tuple[int, Any]] = []  # (first row, cluster): see _segments
        self._arrays: dict[str, NDArray] = {}
        self.reasons: list[str] = []

    def __len__(self) -> int:
        return self._n

    def _allocate(self, tick: TickRecord) -> None:
        cap, size, csize = self._cap, self.size, len(tick.C_des)
        a = {name: np.full((cap, csize if name[0] == "C" or name[:2] == "dC" else size),
                           np.nan) for name in self._VECTORS}
        a.update({name: np.zeros(cap) for name in self._SCALARS})
        a["held"] = np.zeros(cap, bool)
        a["saturated"] = np.zeros(cap, bool)
        a["commands"] = np.zeros((cap, *np.shape(tick.commands)))
        self._arrays = a
        self._cluster = tick.cluster

    def _grow(self) -> None:
        self._cap *= 2
        for name, arr in self._arrays.items():
            new = np.full((self._cap, *arr.shape[1:]), np.nan if arr.dtype == float else 0,
                          dtype=arr.dtype)
            new[: self._n] = arr[: self._n]
            self._arrays[name] = new

    def append(self, tick: TickRecord) -> None:
        """Add one tick (as :meth:`clusterspace.loop.Session.step` returned it)."""
        if not self._arrays:
            self._allocate(tick)
        elif self._n == self._cap:
            self._grow()
        k, a = self._n, self._arrays
        if not self._segments or tick.cluster is not self._segments[-1][1]:
            self._segments.append((k, tick.cluster))
        for name in self._VECTORS:
            v = getattr(tick, name)
            if v is not None:
                a[name][k] = v
        a["t"][k] = tick.t
        a["condition"][k] = tick.condition
        a["compute_time"][k] = tick.compute_time
        a["held"][k] = tick.held
        a["saturated"][k] = tick.saturated
        a["commands"][k] = tick.commands
        self.reasons.append(tick.reason)
        self._n = k + 1

    def recording(self) -> Recording:
        """The ticks so far as a :class:`Recording` (views of the buffer's arrays: later
        appends do not change them)."""
        if not self._n:
            raise ValueError("ticks: expected at least one tick record")
        a = {name: arr[: self._n] for name, arr in self._arrays.items()}
        return Recording(
            t=a["t"], R_true=a["R_true"], R_hat=a["R_hat"],
            C_true=_true_cluster_segments(a["R_true"], self._segments), C_hat=a["C_hat"],
            C_des=a["C_des"], dC_des=a["dC_des"], dR_cmd=a["dR_cmd"], commands=a["commands"],
            condition=a["condition"], held=a["held"], reasons=list(self.reasons),
            compute_time=a["compute_time"], saturated=a["saturated"])
