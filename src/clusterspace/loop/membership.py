"""Robots leaving and joining a running :class:`~clusterspace.loop.Session`.

A :class:`Membership` attached to a session (``Membership(session, controller_for=...)``)
keeps the set of member robots: the robots the cluster is made of. The plant and the
estimator keep every robot; the controller works on the cluster over the members only
(:func:`clusterspace.control.membership.subcluster`). A robot leaves when

* it is detached by command (:meth:`Membership.detach`, or a scheduled event),
* it is silent: no absolute measurement for ``silent_after`` s (the estimator's ``age``),
* it is stuck: commanded to move but estimated to move far less over a window
  (:class:`~clusterspace.control.membership.LossDetector`),

and joins again by :meth:`Membership.attach` (or a scheduled event). At the switch, from the
next tick on:

* the desired motion, always given for the whole cluster (all the plant's robots), is
  re-expressed exactly for the members
  (:class:`~clusterspace.control.membership.ReexpressedMotion`): every robot that stays keeps
  its desired pose and velocity, so its robot-space error is continuous (bumpless);
* the controller is ``controller_for(cluster, members)``, its state carried over through
  robot space (integral, last error, filtered derivative:
  :func:`~clusterspace.control.membership.carry_state`);
* a robot that is not a member is commanded zero velocity; the estimator keeps tracking it
  (so it can rejoin), and its faults no longer hold the cluster: while a fault names a robot
  that is not a member, the members' own inputs are judged by their age against the
  estimator's timeouts (and the fused estimator's position bound).

Each tick's record is in the layout of the whole cluster (``session.cluster``): robot vectors
for every robot (a non-member's command is zero), cluster vectors by variable name, NaN for a
variable the members' cluster does not have; its ``cluster`` computes ``C_true`` the same way.
:attr:`Membership.events` lists every change (time, robot, join or leave, why).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clusterspace.control.membership import (
    LossDetector,
    ReexpressedMotion,
    carry_state,
    check_keep,
    map_between,
    robot_rows,
)
from clusterspace.control.membership import subcluster as default_subcluster
from clusterspace.loop.parts import CommandedEstimator
from clusterspace.loop.record import TickRecord

__all__ = ["Membership", "MembershipEvent", "member_fault"]

_ROBOT = re.compile(r"^robot (\d+):")


@dataclass(frozen=True)
class MembershipEvent:
    """A change of members: at ``t`` robot ``robot`` (1-based) did ``action`` (``"leave"`` or
    ``"join"``) because ``why``; ``members`` (1-based) are the members from then on."""

    t: float
    robot: int
    action: str
    why: str
    members: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        """The event as JSON-ready values."""
        return {"t": self.t, "robot": self.robot, "action": self.action, "why": self.why,
                "members": list(self.members)}


def member_fault(estimator: Any, t: float, why: str | None, members: Sequence[int]
                 ) -> str | None:
    """The estimator's fault ``why`` as it concerns the ``members`` (0-based) only.

    A fault naming a member (``"robot k: ..."``) stands. One naming another robot, or none
    (``"not every robot seen yet"``), is judged again on the members alone: each member's
    ``age(t)`` against the smaller of the estimator's ``position_timeout`` and
    ``heading_timeout``, and, for an estimator with ``position_sigma()``, each member's
    position uncertainty against ``max_position_sigma``. An estimator without ``age``
    keeps its fault (the loop holds: safe).
    """
    if why is None:
        return None
    hit = _ROBOT.match(why)
    if hit is not None and int(hit.group(1)) - 1 in members:
        return why
    age_of = getattr(estimator, "age", None)
    if not callable(age_of):
        return why
    ages = np.asarray(age_of(t), dtype=float)
    limits = [float(v) for v in (getattr(estimator, "position_timeout", None),
                                 getattr(estimator, "heading_timeout", None))
              if v is not None and math.isfinite(float(v))]
    limit = min(limits, default=math.inf)
    for r in members:
        a = float(ages[r])
        if not math.isfinite(a):
            return f"robot {r + 1}: not seen yet"
        if a > limit:
            return f"robot {r + 1}: no fresh input for {a:.3g} s, over the {limit:g} s timeout"
    sigma_of = getattr(estimator, "position_sigma", None)
    bound = getattr(estimator, "max_position_sigma", None)
    if callable(sigma_of) and bound is not None:
        sig = np.asarray(sigma_of(), dtype=float)
        for r in members:
            if not float(sig[r]) <= float(bound):
                return (f"robot {r + 1}: position uncertainty {float(sig[r]):.2f} m over the "
                        f"{float(bound):g} m bound")
    return None


class _MemberPlant:
    """The plant as the members' loop sees it: member rows of poses, commands embedded with
    zero rows for the other robots."""

    def __init__(self, plant: Any, members: tuple[int, ...], k: int) -> None:
        self.plant = plant
        self.members = list(members)
        self.n = len(members)
        self._full = np.zeros((plant.n, k))
        self.last_true: NDArray | None = None
        self.last_commands = self._full.copy()

    def sense(self, t: float) -> list[Any]:
        return self.plant.sense(t)

    def true_poses(self) -> NDArray | None:
        true = self.plant.true_poses()
        self.last_true = None if true is None else np.asarray(true, dtype=float)
        return None if true is None else self.last_true[self.members]

    def actuate(self, t: float, commands: NDArray) -> None:
        full = self._full.copy()
        full[self.members] = commands
        self.last_commands = full
        self.plant.actuate(t, full)

    def advance(self, t_next: float) -> None:
        self.plant.advance(t_next)

    def close(self) -> None:
        self.plant.close()


class _MemberEstimator:
    """The estimator as the members' loop sees it: member blocks of the estimate, faults that
    concern members, commands embedded with zero rows."""

    def __init__(self, estimator: Any, members: tuple[int, ...], m: int, n_all: int,
                 k: int) -> None:
        self.estimator = estimator
        self.members = members
        self.n = len(members)
        self._rows = np.array([r * m + j for r in members for j in range(m)], dtype=np.intp)
        self._m = m
        self._full_cmd = np.zeros((n_all, k))
        self.last: NDArray | None = None

    @property
    def ready(self) -> bool:
        if self.estimator.ready:
            return True
        return self.last is not None and bool(np.isfinite(self.last[self._rows]).all())

    def update(self, t: float, measurements: Any) -> NDArray | None:
        R = self.estimator.update(t, measurements)
        self.last = None if R is None else np.asarray(R, dtype=float).reshape(-1)
        return None if R is None else self.last[self._rows]

    def fault(self, t: float) -> str | None:
        return member_fault(self.estimator, t, self.estimator.fault(t), self.members)

    def command(self, t: float, commands: NDArray) -> None:
        full = self._full_cmd.copy()
        full[list(self.members)] = commands
        self.estimator.command(t, full)


class _MemberLayout:
    """KIN of the members' cluster on every robot's poses, in the whole cluster's layout
    (what a record's ``cluster`` does for ``C_true``)."""

    def __init__(self, base: Any, active: Any, rows: NDArray[np.intp], to_base: NDArray,
                 from_active: NDArray) -> None:
        self.base, self.active = base, active
        self.n, self.m, self.size = base.n, base.m, base.size
        self._rows, self._to, self._from = rows, to_base, from_active

    def embed(self, C: NDArray | None) -> NDArray[np.float64] | None:
        """A cluster vector (or rows of them) of the members' cluster in the whole layout."""
        if C is None:
            return None
        C = np.asarray(C, dtype=float)
        out = np.full((*C.shape[:-1], self.size), np.nan)
        out[..., self._to] = C[..., self._from]
        return out

    def forward(self, R: Any) -> NDArray[np.float64]:
        R = np.asarray(R, dtype=float)
        return self.embed(self.active.forward(R[..., self._rows]))


class Membership:
    """The member robots of a running session, and the switches when they change.

    Parameters
    ----------
    session : Session
        The session to attach to (``session.membership`` is set). Its cluster, controller and
        desired motion are those of the whole: every robot the plant drives.
    controller_for : callable
        ``controller_for(cluster, members) -> Controller`` for the cluster over ``members``
        (0-based, sorted): the scenario layer builds it from the scenario's gains
        (:func:`~clusterspace.control.membership.subset_gains`).
    members : sequence of int, optional
        The members at the start (0-based); default every robot.
    subcluster : callable, optional
        ``subcluster(cluster, members) -> Cluster``; default
        :func:`clusterspace.control.membership.subcluster` (``planar``, the planar built-ins,
        and any cluster with a ``subcluster(keep)`` method, such as a composite).
    detector : LossDetector, optional
        Silent and stuck robots are detached when it finds them; None: by command only.
    schedule : sequence of (t, robot, action)
        Changes at given times: ``robot`` 0-based, ``action`` ``"leave"`` or ``"join"``.

    Examples
    --------
    >>> import clusterspace as cs
    >>> session = cs.sim.build_session("five-lose-one")
    >>> m = session.membership
    >>> m.members
    (0, 1, 2, 3, 4)
    >>> m.detach(2, "by command")
    >>> _ = session.step()
    >>> m.members, m.cluster.n, m.events[-1].why
    ((0, 1, 3, 4), 4, 'by command')
    """

    def __init__(self, session: Any, *, controller_for: Callable[[Any, tuple[int, ...]], Any],
                 members: Sequence[int] | None = None,
                 subcluster: Callable[[Any, Sequence[int]], Any] | None = None,
                 detector: LossDetector | None = None,
                 schedule: Sequence[tuple[float, int, str]] = ()) -> None:
        if not callable(controller_for):
            raise TypeError("controller_for: expected a callable controller_for(cluster, "
                            "members) -> Controller")
        base = session.cluster
        self.base = base
        self._n = base.n
        self._controller_for = controller_for
        self._subcluster = subcluster if subcluster is not None else default_subcluster
        self.detector = detector
        plan = []
        for i, item in enumerate(schedule):
            try:
                t, robot, action = item
            except (TypeError, ValueError) as exc:
                raise ValueError(f"schedule.{i}: expected (t, robot, action), got {item!r}"
                                 ) from exc
            if action not in ("leave", "join"):
                raise ValueError(f"schedule.{i}.action: expected 'leave' or 'join', got "
                                 f"{action!r}")
            if not (isinstance(robot, int | np.integer) and 0 <= robot < self._n):
                raise ValueError(f"schedule.{i}.robot: expected a robot index in "
                                 f"0..{self._n - 1}, got {robot!r}")
            plan.append((float(t), int(robot), action))
        self._schedule = sorted(plan, key=lambda e: e[0])
        self._requests: list[tuple[int, str, str]] = []
        self.events: list[MembershipEvent] = []
        self._base_controller = session.controller
        self._k = session.command_size
        self._t_start = session.t
        self._last_R: NDArray | None = None
        everyone = tuple(range(self._n))
        start = everyone if members is None else check_keep(self._n, members, "members")
        self.members: tuple[int, ...] = everyone
        self.cluster = base
        self.controller = session.controller
        self._motion_src: Any = None
        self._motion: Any = None
        self._views: tuple[Any, ...] | None = None
        self._layout: Any = base
        session.membership = self
        if start != everyone:
            self._switch(session, start)

    # ------------------------------------------------------------------ requests
    def detach(self, robot: int, why: str = "by command") -> None:
        """Detach ``robot`` (0-based) from the next tick on (ignored if not a member)."""
        self._request(robot, "leave", why)

    def attach(self, robot: int, why: str = "by command") -> None:
        """Re-include ``robot`` (0-based) from the next tick on (ignored if a member); its
        desired pose is its place in the whole cluster's desired motion."""
        self._request(robot, "join", why)

    def _request(self, robot: int, action: str, why: str) -> None:
        if isinstance(robot, bool) or not isinstance(robot, int | np.integer) or not (
                0 <= robot < self._n):
            raise ValueError(f"robot: expected a robot index in 0..{self._n - 1}, got "
                             f"{robot!r}")
        self._requests = [*self._requests, (int(robot), action, str(why))]

    def report(self) -> dict[str, Any]:
        """What ``metrics.json`` says of the membership: members now (1-based), the events."""
        return {"members": [r + 1 for r in self.members],
                "cluster": f"{self.cluster.name} of {self.cluster.n} robots",
                "events": [e.as_dict() for e in self.events]}

    # ---------------------------------------------------------------------- tick
    def step(self, session: Any, tick: Callable[[], TickRecord]) -> TickRecord:
        """One servo tick of ``session`` (``tick`` its plain tick) with the members: changes
        due now first, then the tick on the members' cluster, its record in the whole
        cluster's layout."""
        t = session.t
        self._changes(session, t)
        if self._views is None:  # every robot a member, the whole cluster: the plain tick
            rec = tick()
        else:
            rec = self._member_tick(session, tick)
        self._observe(session, rec)
        return rec

    def _ages(self, session: Any, t: float) -> NDArray[np.float64] | None:
        """The estimator's ``age(t)`` of every robot (None if it has none)."""
        est = session.estimator if self._views is None else self._views[1].estimator
        age_of = getattr(est, "age", None)
        return np.asarray(age_of(t), dtype=float) if callable(age_of) else None

    def _changes(self, session: Any, t: float) -> None:
        todo: list[tuple[int, str, str]] = []
        while self._schedule and self._schedule[0][0] <= t + 1e-9:
            _, robot, action = self._schedule.pop(0)
            todo.append((robot, action, "scheduled"))
        if self._requests:
            todo += self._requests
            self._requests = []
        det = self.detector
        if det is not None:
            ages = self._ages(session, t)
            for loss in (det.silent(self.members, ages, t - self._t_start)
                         + det.stuck(self.members)):
                todo.append((loss.robot, "leave", loss.why))
        members = set(self.members)
        changes = []
        for robot, action, why in todo:
            if action == "leave" and robot in members:
                if len(members) <= 2:
                    continue  # a cluster needs two robots: the last two stay (documented)
                members.discard(robot)
                changes.append((robot, action, why))
            elif action == "join" and robot not in members:
                members.add(robot)
                changes.append((robot, action, why))
        if not changes:
            return
        self._switch(session, tuple(sorted(members)))
        shown = tuple(r + 1 for r in self.members)
        for robot, action, why in changes:
            self.events.append(MembershipEvent(float(t), robot + 1, action, why, shown))
            if det is not None:
                det.forget(robot)

    def _switch(self, session: Any, members: tuple[int, ...]) -> None:
        """Make ``members`` the cluster: its cluster, controller, motion and state."""
        old_members, old_cluster = self.members, self.cluster
        everyone = members == tuple(range(self._n))
        cluster = self.base if everyone else self._subcluster(self.base, members)
        controller = (self._base_controller if everyone
                      else self._controller_for(cluster, members))
        M = None
        R = self._last_R
        if R is not None and np.isfinite(R).all():
            try:
                M = map_between(old_cluster, old_members, cluster, members, R)
            except ValueError:  # singular at the last estimate: start afresh
                M = None
        session._state = carry_state(session._state, controller.initial_state(), M)
        self.members, self.cluster, self.controller = members, cluster, controller
        self._motion_src = None
        if everyone:
            self._views = None
            self._layout = self.base
            return
        rows = robot_rows(self.base, members)
        base_index = {name: j for j, name in enumerate(self.base.cluster_vars)}
        pairs = [(base_index[name], j) for j, name in enumerate(cluster.cluster_vars)
                 if name in base_index]
        to_base = np.array([a for a, _ in pairs], dtype=np.intp)
        from_active = np.array([b for _, b in pairs], dtype=np.intp)
        self._layout = _MemberLayout(self.base, cluster, rows, to_base, from_active)
        plant = self._real(session.plant, 0)
        estimator = self._real(session.estimator, 1)
        self._views = (_MemberPlant(plant, members, self._k),
                       _MemberEstimator(estimator, members, self.base.m, self._n, self._k),
                       rows)

    def _real(self, part: Any, i: int) -> Any:
        return part if self._views is None else (self._views[i].plant if i == 0
                                                 else self._views[i].estimator)

    def _member_tick(self, session: Any, tick: Callable[[], TickRecord]) -> TickRecord:
        plant_view, est_view, rows = self._views
        base_motion = session._desired
        if self._motion_src is not base_motion:
            self._motion = ReexpressedMotion(base_motion, self.base, self.cluster, self.members)
            self._motion_src = base_motion
        saved = (session.cluster, session.controller, session.estimator, session.plant,
                 session._desired, session._zero_cmd, session._zero_dR, session._commanded,
                 session.adapter)
        adapter = saved[8]
        m = self.base.m

        def member_adapter(poses: NDArray, dR: NDArray) -> NDArray:
            # the robots' adapter takes every robot: the others at zero velocity (from any
            # pose: an adapter gives zero commands for zero velocity; theirs may be unknown)
            full_poses = np.zeros((self._n, m))
            full_poses[list(self.members)] = poses
            full_dR = np.zeros((self._n, m))
            full_dR[list(self.members)] = dR
            return np.asarray(adapter(full_poses, full_dR), float)[list(self.members)]

        session.adapter = member_adapter
        session.cluster, session.controller = self.cluster, self.controller
        session.estimator, session.plant = est_view, plant_view
        session._desired = self._motion
        session._zero_cmd = np.zeros((self.cluster.n, self._k))
        session._zero_dR = np.zeros(self.cluster.size)
        session._commanded = (est_view if isinstance(est_view.estimator, CommandedEstimator)
                              else None)
        try:
            rec = tick()
        finally:
            (session.cluster, session.controller, session.estimator, session.plant,
             desired, session._zero_cmd, session._zero_dR, session._commanded,
             session.adapter) = saved
            if session._desired is self._motion:  # (not replaced meanwhile by another thread)
                session._desired = desired
        lay = self._layout
        R_true = None if plant_view.last_true is None else plant_view.last_true.reshape(-1)
        R_hat = None if rec.R_hat is None or est_view.last is None else est_view.last.copy()
        dR = np.zeros(self.base.size)
        dR[rows] = rec.dR_cmd
        return TickRecord._of(
            rec.t, R_true, R_hat, lay.embed(rec.C_hat), lay.embed(rec.C_des),
            lay.embed(rec.dC_des), dR, plant_view.last_commands.copy(), rec.condition,
            rec.held, rec.reason, rec.compute_time, rec.saturated, lay)

    def _observe(self, session: Any, rec: TickRecord) -> None:
        if rec.R_hat is not None:
            self._last_R = rec.R_hat
        det = self.detector
        if det is None:
            return
        ages = self._ages(session, rec.t)
        m = self.base.m
        pos = None if rec.R_hat is None else rec.R_hat.reshape(-1, m)[:, :2]
        cmd = None if rec.held else np.asarray(rec.dR_cmd).reshape(-1, m)[:, :2]
        det.observe(rec.t, pos, cmd, ages)
