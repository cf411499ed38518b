"""Template switching (paper Sec. VIII-A): change the cluster definition while running.

Templates are clusters by name from the one registry, :func:`clusterspace.cluster`: the
built-ins (``line3`` is the 3-robot *line*, regular where ``triangle3`` is singular) and
relabelled ones (``"triangle3[213]"``).

* :class:`SmoothMoves`: a desired motion in any template's variables, quintic
  (zero velocity and acceleration at both ends) legs from a start pose through targets.
* :class:`Reexpressed`: a desired motion given in one template, re-expressed in another
  through robot space (``C' = KIN'(INVKIN(C))``, velocity by central differences, so it works
  even where the first template is singular).
* :class:`TemplateSwitcher`: a controller (same ``initial_state``/``step`` interface as
  :class:`~clusterspace.control.ClusterController`) that runs one template's controller at a
  time and switches between them on a schedule, on request, or by a rule, with **bumpless
  transfer**: the new template's desired motion starts from the old desired pose re-expressed
  in the new template (so the robot-space error does not jump), the robot command is
  cross-faded from the old controller's to the new one's over ``blend_time`` (C^2 quintic
  smoothstep), and a slew limiter, applied last, keeps every robot's command within the
  acceleration limit. A :class:`~clusterspace.control.avoidance.SafetyFilter` can be applied
  just before it.

The switcher takes ``C_hat``/``C_des`` in its *reference* template (the one the session uses
for KIN and logs) and recovers the robot poses by INVKIN, which is exact.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import SingularConfigurationError, wrap_angle
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "Phase",
    "Reexpressed",
    "SmoothMoves",
    "SwitchInfo",
    "SwitcherState",
    "TemplateSwitcher",
    "equivalent_geometry_rule",
]

# ----------------------------------------------------------------------------- motions
def _quintic(s: float) -> tuple[float, float]:
    """Smoothstep of order 5 and its derivative, for s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2


@dataclass
class SmoothMoves:
    """Desired motion: quintic legs from ``start`` through targets, in one template.

    Parameters
    ----------
    cluster : Cluster
        Template whose variables the targets name.
    start : array_like, shape (N,)
        Pose at ``t0`` (for a switch: the old desired pose re-expressed in this template).
    legs : sequence of (duration, {variable: value})
        Each leg moves the named variables to their values in ``duration`` s; unnamed
        variables hold. Angles in rad (angle legs take the short way round).
    t0 : float
        Start time, s.
    """

    cluster: Cluster
    start: ArrayLike
    legs: Sequence[tuple[float, Mapping[str, float]]]
    t0: float = 0.0
    _knots: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        C = np.array(self.start, dtype=float)
        ang = self.cluster.angle_mask
        t = float(self.t0)
        self._knots = []
        for i, (dur, targets) in enumerate(self.legs):
            if not dur > 0:
                raise ValueError(f"legs[{i}]: expected a positive duration, got {dur!r}")
            C1 = C.copy()
            for name, v in targets.items():
                j = self.cluster.index(name)
                C1[j] = C[j] + float(wrap_angle(v - C[j])) if ang[j] else float(v)
            self._knots.append((t, float(dur), C.copy(), C1 - C))
            C, t = C1, t + float(dur)
        self._end = C

    @property
    def end_time(self) -> float:
        return self._knots[-1][0] + self._knots[-1][1] if self._knots else self.t0

    def __call__(self, t: float) -> tuple[NDArray, NDArray]:
        for t_start, dur, C0, dC in self._knots:
            if t < t_start + dur:
                s, ds = _quintic((t - t_start) / dur)
                out = C0 + s * dC
                return self._wrap(out), (ds / dur) * dC if t >= t_start else 0 * dC
        return self._wrap(self._end.copy()), np.zeros(self.cluster.size)

    def _wrap(self, C: NDArray) -> NDArray:
        a = self.cluster.angle_mask
        C[a] = wrap_angle(C[a])
        return C


class Reexpressed:
    """A desired motion in template ``source`` re-expressed in template ``target``.

    ``C'(t) = target.forward(source.inverse(C(t)))``; ``dC'`` by a central difference of
    ``C'`` over ``h`` (angles unwrapped), so it stays finite where ``source`` is singular.
    """

    def __init__(self, motion: Callable[[float], tuple[ArrayLike, ArrayLike]],
                 source: Cluster, target: Cluster, h: float = 1e-3) -> None:
        self.motion, self.source, self.target, self.h = motion, source, target, float(h)

    def pose(self, t: float) -> NDArray:
        C, _ = self.motion(t)
        return self.target.forward(self.source.inverse(np.asarray(C, dtype=float)))

    def __call__(self, t: float) -> tuple[NDArray, NDArray]:
        C = self.pose(t)
        d = self.pose(t + self.h) - self.pose(t - self.h)
        a = self.target.angle_mask
        d[a] = wrap_angle(d[a])
        return C, d / (2 * self.h)


# ----------------------------------------------------------------------------- switcher
@dataclass
class Phase:
    """One template the switcher can run.

    Parameters
    ----------
    name : str
    controller : ClusterController
        Built on the phase's template (``controller.cluster``).
    motion : callable or None
        ``None``: re-express the session's desired motion (reference template) into this
        template every tick (operator keeps one metaphor; the equivalent-geometry case).
        A callable ``make(start_pose, t0) -> motion``: the phase's own desired motion in its
        template's variables, built at the switch from the old desired pose re-expressed
        here (bumpless).
    """

    name: str
    controller: Any
    motion: Callable[[NDArray, float], Callable] | None = None

    @property
    def cluster(self) -> Cluster:
        return self.controller.cluster


@dataclass(frozen=True)
class SwitcherState:
    """Tick-to-tick state of :class:`TemplateSwitcher`.

    ``motion`` is the active phase's own desired motion (None: re-expressed session motion);
    ``old``/``old_motion``/``blend_start`` describe the phase being faded out after a switch;
    ``fired`` holds the schedule times already acted on; ``log`` every switch as
    ``(t, from, to)``.
    """

    tick: int
    t: float
    active: int
    states: tuple
    motion: Any = None
    prev_dR: NDArray | None = None
    old: int | None = None
    old_motion: Any = None
    blend_start: float = -math.inf
    fired: tuple = ()
    log: tuple = ()


@dataclass(frozen=True)
class SwitchInfo:
    """Per-tick info: the active controller's fields plus the switcher's own."""

    dC_cmd: NDArray
    error: NDArray
    condition: float
    saturated: bool
    guard_active: bool
    scale: float = 1.0
    reason: str = ""
    template: str = ""
    blend: float = 1.0
    slew_limited: bool = False


class TemplateSwitcher:
    """Run one template's controller at a time; switch with bumpless transfer.

    Parameters
    ----------
    reference : Cluster
        Template of the ``C_hat``, ``C_des`` and ``dC_des`` passed to :meth:`step`.
    phases : sequence of Phase
        The templates; ``phases[0]`` is active at the start.
    schedule : sequence of (t, phase name)
        Timed switches.
    rule : callable, optional
        ``rule(t, R_hat, R_des, active_name) -> phase name or None``, evaluated every tick
        (for example :func:`equivalent_geometry_rule`).
    blend_time : float
        Cross-fade time of the robot command at a switch, s.
    accel_limit : float or None
        Largest change rate of any robot's commanded translational velocity, m/s^2
        (``None``: no slew limit).
    angular_accel_limit : float or None
        The same for the commanded turn rate, rad/s^2.
    safety : SafetyFilter, optional
        Applied to the robot-space command just before the slew limiter.
    t0 : float
        Time of the first tick, s.
    policy : ShapePolicy, optional
        Shape limits applied to the desired motion passed to :meth:`step` (reference
        template), and its barrier term to every phase whose template is the reference
        (:class:`~clusterspace.control.singularity.ShapePolicy`).
    clock : callable, optional
        ``clock() -> t``: the loop's time (for example ``lambda: session.t``). Without it the
        switcher counts ``dt`` per tick, which misses ticks the session holds.

    Notes
    -----
    A session resets its controller with ``initial_state()`` after a hold. After the first
    tick the switcher's ``initial_state()`` therefore keeps the active phase, its time and its
    switch log, and only resets the phases' controllers, the fade and the slew memory (the
    robots are at rest after a hold).
    """

    def __init__(
        self,
        reference: Cluster,
        phases: Sequence[Phase],
        *,
        schedule: Sequence[tuple[float, str]] = (),
        rule: Callable[[float, NDArray, NDArray, str], str | None] | None = None,
        blend_time: float = 2.0,
        accel_limit: float | None = 1.0,
        angular_accel_limit: float | None = None,
        safety: Any = None,
        t0: float = 0.0,
        policy: Any = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        if not phases:
            raise ValueError("phases: expected at least one phase")
        self.cluster = reference
        self.phases = list(phases)
        self._names = [p.name for p in self.phases]
        if len(set(self._names)) != len(self._names):
            raise ValueError(f"phases: names must be unique, got {self._names}")
        if self.phases[0].motion is not None:
            raise ValueError("phases[0]: the first phase runs the desired motion given to step; "
                             "give it motion=None")
        for p in self.phases:
            if p.cluster.n != reference.n:
                raise ValueError(f"phase {p.name}: expected {reference.n} robots")
        self.schedule = sorted((float(t), self._index(nm)) for t, nm in schedule)
        self.rule = rule
        if not blend_time >= 0:
            raise ValueError(f"blend_time: expected >= 0, got {blend_time!r}")
        self.blend_time = float(blend_time)
        for what, v in (("accel_limit", accel_limit), ("angular_accel_limit",
                                                        angular_accel_limit)):
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{what}: expected a positive number or None, got {v!r}")
        self.accel_limit = accel_limit
        self.angular_accel_limit = angular_accel_limit
        self.safety = safety
        self.t0 = float(t0)
        m = reference.m
        rmask = reference.robot_angle_mask.reshape(reference.n, m)
        self._trans = [np.flatnonzero(~rmask[i]) + i * m for i in range(reference.n)]
        self._rot = np.concatenate([np.flatnonzero(rmask[i]) + i * m
                                    for i in range(reference.n)])
        self._pending: str | None = None
        self.policy = policy
        self.clock = clock
        self._last: SwitcherState | None = None

    def _index(self, name: str) -> int:
        try:
            return self._names.index(name)
        except ValueError:
            raise ValueError(f"phase: unknown name {name!r}; expected one of {self._names}"
                             ) from None

    @property
    def phase_names(self) -> tuple[str, ...]:
        return tuple(self._names)

    @property
    def controlled(self) -> NDArray[np.bool_]:
        """Mask of the reference template's controlled variables (the first phase's), for
        displays such as the pilot station, which speak the reference template."""
        return np.asarray(self.phases[0].controller.controlled, dtype=bool)

    def request(self, name: str) -> None:
        """Switch to phase ``name`` at the next tick (pilot, operator)."""
        self._index(name)
        self._pending = name

    def initial_state(self) -> SwitcherState:
        states = tuple(p.controller.initial_state() for p in self.phases)
        if self._last is None:
            # robots start at rest: the slew limit applies from the first tick
            return SwitcherState(0, self.t0, 0, states, prev_dR=np.zeros(self.cluster.size))
        return replace(self._last, states=states, prev_dR=np.zeros(self.cluster.size),
                       old=None, old_motion=None)

    # ------------------------------------------------------------------ tick
    def step(self, state: SwitcherState, C_hat: ArrayLike, C_des: ArrayLike,
             dC_des: ArrayLike | None, dt: float):
        """One servo tick (see the class docstring); returns ``(dR, state, info)``."""
        ref = self.cluster
        C_hat = np.asarray(C_hat, dtype=float)
        C_des = np.asarray(C_des, dtype=float)
        dC_des = np.zeros(ref.size) if dC_des is None else np.asarray(dC_des, dtype=float)
        t = float(self.clock()) if self.clock is not None else state.t
        zeros = np.zeros(ref.size)
        if not (np.isfinite(C_hat).all() and np.isfinite(C_des).all()):
            # lost inputs: zero command, and the next command starts from rest
            new = replace(state, tick=state.tick + 1, t=t + dt, prev_dR=zeros)
            return zeros, new, SwitchInfo(zeros, zeros, math.inf, False, False, 0.0,
                                          "no input", self._names[state.active], 1.0)
        if self.policy is not None:
            # keep the operator's desired shape inside the limits (away from singular shapes)
            C_des, dC_des, _ = self.policy.apply(ref, C_des, dC_des)
        R_hat = ref.inverse(C_hat)
        try:
            R_des = ref.inverse(C_des)
        except SingularConfigurationError:
            R_des = R_hat

        # which phase should be active now: schedule, then operator request, then rule
        target = state.active
        fired = state.fired
        for ts, idx in self.schedule:
            if ts <= t + 1e-9 and ts not in fired:
                target, fired = idx, (*fired, ts)
        if self._pending is not None:
            target, self._pending = self._index(self._pending), None
        if self.rule is not None:
            name = self.rule(t, R_hat, R_des, self._names[target])
            if name is not None:
                target = self._index(name)

        states = list(state.states)
        active, motion = state.active, state.motion
        old, old_motion, blend_start, log = (state.old, state.old_motion, state.blend_start,
                                             state.log)
        if target != active:
            prev, nxt = self.phases[active], self.phases[target]
            # bumpless: the new desired motion starts at the old desired pose, re-expressed
            C_prev_des, _ = self._desired_in(prev, motion, t, C_des, dC_des, R_des)
            start = nxt.cluster.forward(prev.cluster.inverse(C_prev_des))
            old, old_motion, blend_start = active, motion, t
            motion = None if nxt.motion is None else nxt.motion(start, t)
            states[target] = nxt.controller.initial_state()
            log = (*log, (t, prev.name, nxt.name))
            active = target

        phase = self.phases[active]
        Cd, dCd = self._desired_in(phase, motion, t, C_des, dC_des, R_des)
        dR, states[active], info = self._step_phase(phase, states[active], R_hat, Cd, dCd, dt)
        w = 1.0
        if old is not None:
            s = (t - blend_start) / self.blend_time if self.blend_time > 0 else 1.0
            if s < 1.0:
                w = _quintic(s)[0]
                oldp = self.phases[old]
                try:
                    # the old controller keeps running on its own desired motion during the fade
                    Cd_o, dCd_o = self._desired_in(oldp, old_motion, t, C_des, dC_des, R_des)
                    dR_o, states[old], _ = self._step_phase(oldp, states[old], R_hat, Cd_o,
                                                            dCd_o, dt)
                except SingularConfigurationError:
                    dR_o = state.prev_dR if state.prev_dR is not None else dR
                dR = (1.0 - w) * dR_o + w * dR
            else:
                old, old_motion = None, None
        if self.safety is not None:
            dR = self.safety.apply(R_hat, dR, ref.m)
        # last: no robot's command changes faster than the acceleration limit allows (the
        # barrier of the safety filter tightens gradually, so this rarely delays it)
        dR, limited = self._slew(dR, state.prev_dR, dt)
        dR = np.where(np.isfinite(dR), dR, 0.0)
        new = SwitcherState(state.tick + 1, t + dt, active, tuple(states), motion, dR.copy(),
                            old, old_motion, blend_start, fired, log)
        self._last = new
        sinfo = SwitchInfo(info.dC_cmd, info.error, info.condition, info.saturated,
                           info.guard_active, info.scale, info.reason, phase.name, w, limited)
        return dR, new, sinfo

    def _desired_in(self, phase: Phase, motion, t, C_des, dC_des, R_des):
        cl = phase.cluster
        if phase.motion is not None and motion is not None:
            return motion(t)
        if cl is self.cluster:
            return C_des, dC_des
        C = cl.forward(R_des)
        try:
            dR = self.cluster.robot_velocity(C_des, dC_des)
            dC = cl.cluster_velocity(R_des, dR)
        except SingularConfigurationError:
            dC = np.zeros(cl.size)
        return C, dC

    def _step_phase(self, phase: Phase, st, R_hat, Cd, dCd, dt):
        C_hat = phase.cluster.forward(R_hat)
        return phase.controller.step(st, C_hat, Cd, dCd, dt)

    def _slew(self, dR: NDArray, prev: NDArray | None, dt: float) -> tuple[NDArray, bool]:
        if prev is None:
            return dR, False
        out = dR.copy()
        limited = False
        if self.accel_limit is not None:
            step = self.accel_limit * dt
            for idx in self._trans:
                dv = out[idx] - prev[idx]
                norm = float(np.linalg.norm(dv))
                if norm > step:
                    out[idx] = prev[idx] + dv * (step / norm)
                    limited = True
        if self.angular_accel_limit is not None and self._rot.size:
            step = self.angular_accel_limit * dt
            dw = np.clip(out[self._rot] - prev[self._rot], -step, step)
            limited = limited or bool((prev[self._rot] + dw != out[self._rot]).any())
            out[self._rot] = prev[self._rot] + dw
        return out, limited


def equivalent_geometry_rule(operator: Cluster, regular: str, relabelled: str,
                             enter: float = 200.0, leave: float = 50.0):
    """Switch to the relabelled template while the operator's desired shape is ill-conditioned.

    Returns a ``rule`` for :class:`TemplateSwitcher`: it asks for ``relabelled`` when
    ``cond(J^-1)`` of the operator template at the desired pose exceeds ``enter`` and for
    ``regular`` once it falls below ``leave`` (hysteresis, so it does not chatter).
    """
    if not enter > leave > 1:
        raise ValueError("equivalent_geometry_rule: expected enter > leave > 1")

    def rule(t: float, R_hat: NDArray, R_des: NDArray, active: str) -> str | None:
        try:
            kappa = float(operator.condition(operator.forward(R_des)))
        except SingularConfigurationError:
            kappa = math.inf
        if active == regular and kappa > enter:
            return relabelled
        if active == relabelled and kappa < leave:
            return regular
        return None

    return rule
