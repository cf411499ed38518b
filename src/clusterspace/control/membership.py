"""Robots leaving and joining a running cluster: the control math of a membership change.

When a robot is lost (silent, stuck, or detached by command) the remaining robots are
re-expressed as a smaller cluster, and when one comes back the cluster grows again. This
module holds what that takes, as plain functions and small classes (the servo loop's
:class:`clusterspace.loop.membership.Membership` sequences them):

* :func:`subcluster`: the cluster over a subset of robots (``planar(n)`` gives
  ``planar(k)``; a planar built-in keeps ``line2`` for 2 robots, ``triangle3`` for 3 and
  ``planar(k)`` beyond; any cluster class with a ``subcluster(keep)`` method gives its own,
  which is how a composite cluster drops a leaf).
* :class:`ReexpressedMotion`: the desired motion of the whole, re-expressed exactly for the
  subset: the kept robots' desired poses are ``select(INVKIN(C_des))`` and their desired
  velocities ``select(J^-1 dC_des)``, so ``C_des' = KIN'(...)``, ``dC_des' = J' (...)``. A
  robot that stays keeps its desired pose and velocity at the switch.
* :func:`map_between`: the linear map of cluster-space error vectors from one cluster to the
  other through robot space (``J' S J^-1``), used to carry a controller's integrator and
  derivative memory over the switch (:func:`carry_state`).
* :func:`subset_gains`: a gain (or limit) dict by variable name for the smaller cluster.
* :class:`LossDetector`: which robots are silent (no absolute measurement for
  ``silent_after`` s) or stuck (commanded to move but estimated to move far less over a
  window).

Robot indices here are 0-based; messages name robots 1-based ("robot 3"), as the estimators
do. Everything is ENU, SI, radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

# the subset rules are kinematics (a composite cluster applies them to its leaves); they are
# part of this module's interface too
from clusterspace.kinematics.composite import check_keep, subcluster

__all__ = [
    "Loss",
    "LossDetector",
    "ReexpressedMotion",
    "carry_state",
    "check_keep",
    "map_between",
    "robot_rows",
    "subcluster",
    "subset_gains",
]


def robot_rows(cluster: Any, keep: Sequence[int]) -> NDArray[np.intp]:
    """Indices into the robot vector of ``cluster`` of the kept robots' blocks, in order."""
    m = cluster.m
    return np.array([k * m + j for k in keep for j in range(m)], dtype=np.intp)


def _reexpress(base: Any, active: Any, rows: NDArray[np.intp], C: NDArray, dC: NDArray
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    R = base.inverse(C)
    dR = base.robot_velocity(C, dC)
    Rk, dRk = R[rows], dR[rows]
    return active.forward(Rk), active.cluster_velocity(Rk, dRk)


class ReexpressedMotion:
    """A desired motion of ``base`` re-expressed for the cluster ``active`` over ``keep``.

    ``motion(t) -> (C_des, dC_des)`` of the whole; this object's ``(t) -> (C', dC')`` with
    ``C' = KIN'(select(INVKIN(C_des)))`` and ``dC' = J'(...) select(J^-1 dC_des)``: exactly the
    desired poses and velocities of the kept robots, in the smaller cluster's variables.
    Where either cluster is singular it returns NaN (the controller then commands zero,
    reason ``"no input"``).

    Examples
    --------
    >>> import numpy as np
    >>> from clusterspace.control import Regulation
    >>> from clusterspace.kinematics import cluster
    >>> five = cluster("planar", n=5)
    >>> R = np.array([[6.0 * np.cos(a), 6.0 * np.sin(a), 0.0]
    ...               for a in np.linspace(0, 2 * np.pi, 6)[:-1]]).ravel()
    >>> keep = (0, 1, 3, 4)
    >>> four = subcluster(five, keep)
    >>> motion = ReexpressedMotion(Regulation(five, five.forward(R)), five, four, keep)
    >>> C, dC = motion(0.0)
    >>> bool(np.allclose(four.inverse(C), R.reshape(5, 3)[list(keep)].ravel()))
    True
    """

    def __init__(self, motion: Callable[[float], Any], base: Any, active: Any,
                 keep: Sequence[int]) -> None:
        self.motion = motion
        self.base = base
        self.active = active
        self.keep = check_keep(base.n, keep)
        if active.n != len(self.keep):
            raise ValueError(f"active: a cluster of {active.n} robots for {len(self.keep)} kept")
        self.rows = robot_rows(base, self.keep)
        self._nan = np.full(active.size, np.nan)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        C, dC = self.motion(t)
        C = np.asarray(C, dtype=float)
        dC = np.asarray(dC, dtype=float)
        if not (np.isfinite(C).all() and np.isfinite(dC).all()):
            return self._nan.copy(), self._nan.copy()
        try:
            return _reexpress(self.base, self.active, self.rows, C, dC)
        except ValueError:  # SingularConfigurationError: either cluster undefined there
            return self._nan.copy(), self._nan.copy()


def map_between(old: Any, old_keep: Sequence[int], new: Any, new_keep: Sequence[int],
                R_full: NDArray[np.float64]) -> NDArray[np.float64]:
    """The matrix taking a cluster-space vector of ``old`` to one of ``new`` at the robot
    poses ``R_full`` (every robot of the plant, per-robot blocks of ``m``).

    ``M = J_new(R_new) S J_old^-1(C_old)`` where ``S`` keeps, of the old cluster's robots, the
    ones the new cluster has (a robot new to the cluster gets zero). An error ``e`` of the old
    cluster is the same robot-space error for the robots both share as ``M e`` is of the new.
    """
    m = old.m
    R = np.asarray(R_full, dtype=float).reshape(-1, m)
    Ro = R[list(old_keep)].reshape(-1)
    Rn = R[list(new_keep)].reshape(-1)
    Jinv = old.inverse_jacobian(old.forward(Ro))          # (m n_old, N_old)
    S = np.zeros((new.n * m, old.n * m))
    pos = {r: i for i, r in enumerate(old_keep)}
    for j, r in enumerate(new_keep):
        if r in pos:
            i = pos[r]
            S[j * m:(j + 1) * m, i * m:(i + 1) * m] = np.eye(m)
    return new.jacobian(Rn) @ S @ Jinv


def carry_state(state: Any, fresh: Any, M: NDArray[np.float64] | None) -> Any:
    """A controller state for the new cluster: ``fresh`` (its ``initial_state()``) with the
    integral, last error and filtered error derivative of ``state`` mapped by ``M``
    (:func:`map_between`), when both are :class:`~clusterspace.control.ControllerState` s and
    ``M`` is given; else ``fresh`` (any other controller re-initialises). The held J^-1 is
    dropped (re-evaluated on the next tick)."""
    from clusterspace.control.controller import ControllerState

    if M is None or not (isinstance(state, ControllerState)
                         and isinstance(fresh, ControllerState)):
        return fresh
    e_prev = None if state.e_prev is None else M @ state.e_prev
    vals = {"integral": M @ state.integral, "e_prev": e_prev,
            "de_filtered": M @ state.de_filtered}
    if not all(v is None or np.isfinite(v).all() for v in vals.values()):
        return fresh
    return replace(fresh, tick=state.tick, **vals)


def subset_gains(base: Any, active: Any, values: Mapping[str, float]) -> dict[str, float]:
    """A per-variable dict (gains, rate limits) of ``base``'s variables for ``active``.

    Each variable of ``active`` takes the value of ``base``'s variable of the same name; one
    ``base`` does not have (``line2``'s ``d`` from ``triangle3``) takes the mean over
    ``base``'s variables of its kind (position, orientation, relative, shape) that have one;
    a kind without values stays out. With one value per kind (uniform shape gains, as the
    bundled scenario has) the law in robot space is the same before and after a switch, to
    first order in the error: that is what makes the transfer bumpless for the robots that
    stay.
    """
    by_kind: dict[str, list[float]] = {}
    for name, v in values.items():
        by_kind.setdefault(base.cluster_variables[base.index(name)].kind, []).append(float(v))
    out: dict[str, float] = {}
    base_names = set(base.cluster_vars)
    for var in active.cluster_variables:
        if var.name in base_names:
            if var.name in values:
                out[var.name] = float(values[var.name])
        elif by_kind.get(var.kind):
            out[var.name] = float(np.mean(by_kind[var.kind]))
    return out


# ------------------------------------------------------------------------------ detection
@dataclass(frozen=True)
class Loss:
    """One robot found lost: its 0-based index and why (a sentence naming it 1-based)."""

    robot: int
    why: str


class LossDetector:
    """Which member robots are silent or stuck, judged once per servo tick.

    Parameters
    ----------
    n : int
        Number of robots the plant drives.
    dt : float
        Servo period, s.
    silent_after : float or None
        A robot whose last absolute measurement (the estimator's ``age(t)``) is older than
        this, s, is silent. None: not judged. Default 3 s: past the estimators' 1 s timeout
        (the loop holds meanwhile), so a short gap holds the cluster and a long one detaches
        the robot.
    stuck_window : float or None
        Length of the window over which commanded and estimated motion are compared, s.
        None: stuck robots are not judged. Default 5 s (with GPS at 5 Hz, 25 fixes: the
        fitted speed's noise is about ``sigma / 7`` m/s, small against the commanded motion).
    stuck_min_commanded : float
        A robot is judged only over windows in which its commanded displacement (the length
        of the integral of its commanded planar velocity: commands that only answer sensor
        noise point every way and cancel) is at least this long, m. Default 1.0 m.
    stuck_ratio : float
        Stuck when the estimated displacement over the window (a least-squares line through
        the estimated positions, its slope times the window) is under this fraction of the
        commanded displacement. Default 0.25: a robot tracking its commands shows about 1;
        one that does not move shows noise only.
    stale_after : float
        A position whose absolute measurement is older than this, s, is left out of the
        stuck fit (default 0.5 s: two and a half GPS periods at 5 Hz); a window is judged only
        when its latest position is fresh and at least half of its ticks' are.

    Notes
    -----
    :meth:`observe` takes each tick's estimated positions and commanded velocities (ticks
    held by the loop, with zero commands, add no commanded path); :meth:`lost` says who is
    lost among the members given. :meth:`forget` clears a robot's window (at a switch).
    """

    def __init__(self, n: int, dt: float, *, silent_after: float | None = 3.0,
                 stuck_window: float | None = 5.0, stuck_min_commanded: float = 1.0,
                 stuck_ratio: float = 0.25, stale_after: float = 0.5) -> None:
        for name, v in (("silent_after", silent_after), ("stuck_window", stuck_window)):
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a positive time in s or None, got {v!r}")
        if not (stuck_min_commanded > 0 and math.isfinite(stuck_min_commanded)):
            raise ValueError("stuck_min_commanded: expected a positive length in m, got "
                             f"{stuck_min_commanded!r}")
        if not 0 < stuck_ratio < 1:
            raise ValueError(f"stuck_ratio: expected a fraction in (0, 1), got {stuck_ratio!r}")
        if not dt > 0:
            raise ValueError(f"dt: expected a positive servo period, got {dt!r}")
        self.n = int(n)
        self.dt = float(dt)
        self.silent_after = silent_after
        self.stuck_window = stuck_window
        self.stuck_min_commanded = float(stuck_min_commanded)
        self.stuck_ratio = float(stuck_ratio)
        self.stale_after = float(stale_after)
        k = 1 if stuck_window is None else max(3, round(stuck_window / dt))
        self._k = k
        self._t = np.full(k, np.nan)
        self._xy = np.full((k, self.n, 2), np.nan)
        self._step = np.zeros((k, self.n, 2))  # commanded displacement of each tick
        self._count = np.zeros(self.n, dtype=int)
        self._head = 0

    def forget(self, robot: int | None = None) -> None:
        """Clear the window of ``robot`` (all robots when None)."""
        if robot is None:
            self._count[:] = 0
        else:
            self._count[robot] = 0

    def observe(self, t: float, positions: NDArray[np.float64] | None,
                commanded: NDArray[np.float64] | None,
                ages: NDArray[np.float64] | None = None) -> None:
        """One tick: estimated ``(n, 2)`` positions (None: none yet), commanded ``(n, 2)``
        world-frame velocities (None: zero, the loop held) and the estimator's ``age`` of
        each robot's last absolute measurement, s (a position older than ``stale_after`` is
        left out of the fit: a silent robot's frozen estimate is not evidence of a stuck
        one)."""
        if self.stuck_window is None:
            return
        h = self._head
        self._t[h] = t
        if positions is None:
            self._xy[h] = np.nan
        else:
            self._xy[h] = positions
            if ages is not None:
                self._xy[h][~(np.asarray(ages) <= self.stale_after)] = np.nan
        if commanded is None:
            self._step[h] = 0.0
        else:
            self._step[h] = commanded * self.dt
        self._head = (h + 1) % self._k
        self._count = np.minimum(self._count + 1, self._k)

    def stuck(self, members: Sequence[int]) -> list[Loss]:
        """The members whose full window shows commanded motion but far less estimated."""
        if self.stuck_window is None:
            return []
        out = []
        order = (np.arange(self._k) + self._head) % self._k  # oldest first
        t = self._t[order]
        for r in members:
            if self._count[r] < self._k:
                continue
            path = float(np.hypot(*self._step[:, r].sum(axis=0)))
            if path < self.stuck_min_commanded:
                continue
            xy = self._xy[order, r]
            ok = np.isfinite(xy).all(axis=1)
            # judged on fresh evidence: the latest position fresh, and at least half the
            # window's (a robot whose fixes stopped is the silent rule's)
            if not ok[-1] or ok.sum() < max(3, self._k // 2):
                continue
            tt = t[ok] - t[ok].mean()
            den = float(tt @ tt)
            if den <= 0:
                continue
            slope = (tt @ (xy[ok] - xy[ok].mean(axis=0))) / den
            moved = float(np.hypot(*slope)) * (t[-1] - t[0])
            if moved < self.stuck_ratio * path:
                out.append(Loss(int(r), (
                    f"robot {r + 1}: stuck (moved {moved:.2f} m in {t[-1] - t[0]:.3g} s, "
                    f"commanded {path:.2f} m; under {self.stuck_ratio:g} of it)")))
        return out

    def silent(self, members: Sequence[int], ages: NDArray[np.float64] | None,
               elapsed: float = math.inf) -> list[Loss]:
        """The members whose last absolute measurement is older than ``silent_after``; a
        robot never seen counts only once ``elapsed`` (time since the loop started, s) is
        over ``silent_after`` too."""
        if self.silent_after is None or ages is None:
            return []
        out = []
        for r in members:
            age = float(ages[r])
            if age <= self.silent_after or (not math.isfinite(age)
                                            and elapsed <= self.silent_after):
                continue
            what = (f"no fix for {age:.3g} s" if math.isfinite(age)
                    else f"never seen in {elapsed:.3g} s")
            out.append(Loss(int(r), f"robot {r + 1}: silent ({what}, over "
                                    f"{self.silent_after:g} s)"))
        return out
