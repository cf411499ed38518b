"""Desired-motion sources the pilot station hands to the live session.

Piloting never computes robot commands: it only says where the cluster should be and how fast
that is moving, as a desired motion ``motion(t) -> (C_des, dC_des)`` (the same callable shape
as ``clusterspace.control.trajectories``), which the session's controller tracks exactly as
in ``clusterspace run``. Three sources:

- :class:`Setpoint`: constant cluster setpoints (regulation), edited from the page;
- :class:`PilotedMotion`: a setpoint moved by the operator's cluster-velocity demand (gamepad or
  keyboard), with rate and acceleration limits applied here, on the server: translation,
  heading and size for every cluster, and climb, pitch and roll for 3-D clusters;
- :class:`PausableMotion`: the scenario's own trajectory with pause and resume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import Motion, SingularConfigurationError, wrap_angle
from clusterspace.kinematics import Cluster

__all__ = [
    "MAX_SETPOINT_ANGLE",
    "PILOT_AXES",
    "PausableMotion",
    "PilotLimits",
    "PilotedMotion",
    "Setpoint",
    "check_setpoint",
    "heading_variable",
    "pilot_axes",
]



@dataclass(frozen=True)
class PilotLimits:
    """Bounds on what the operator may ask for (applied server side).

    Attributes
    ----------
    speed : float
        Largest piloted cluster translation speed, m/s (full stick).
    accel : float
        Largest change of the piloted translation velocity, m/s^2.
    turn_rate : float
        Largest piloted turn rate of the cluster frame, rad/s.
    turn_accel : float
        Largest change of the piloted turn rate, rad/s^2.
    size_rate : float
        Largest piloted resize rate of the cluster's size (its largest length), m/s.
    size_accel : float
        Largest change of the resize rate, m/s^2.
    min_size, max_size : float
        The piloted size stays within these bounds, m; setpoint lengths must not exceed
        ``max_size`` in magnitude.
    workspace : float
        Setpoint positions must satisfy ``|xc|, |yc| <= workspace``, m.
    climb_rate : float
        Largest piloted climb or descent rate of the cluster centre (``zc``), m/s (3-D
        clusters).
    climb_accel : float
        Largest change of the piloted climb rate, m/s^2.
    tilt_rate : float
        Largest piloted rate of the cluster's pitch and roll (``pitchc``, ``rollc``), rad/s.
    tilt_accel : float
        Largest change of the piloted tilt rates, rad/s^2.
    max_tilt : float
        Piloting tilts the cluster no further than ``|pitchc|, |rollc| <= max_tilt``, rad (a
        tilt already beyond it, from a trajectory or a setpoint, may only come back).
    min_altitude : float
        The cluster centre's height ``zc`` stays at or above this, m: piloting stops there and
        a setpoint below it is refused (3-D clusters). Use a negative value for robots below
        the reference (underwater).
    condition_limit : float
        A setpoint whose ``cond(J^-1)`` exceeds this is refused (too close to a singularity).
    min_separation : float or None
        A setpoint that puts two robots' centres closer than this is refused, m. None (the
        default): twice the scenario's robot radius (see :class:`~clusterspace.pilot.station.
        PilotStation`).
    """

    speed: float = 0.6
    accel: float = 1.0
    turn_rate: float = math.radians(20.0)
    turn_accel: float = math.radians(40.0)
    size_rate: float = 0.6
    size_accel: float = 1.0
    min_size: float = 1.0
    max_size: float = 60.0
    workspace: float = 1000.0
    climb_rate: float = 0.3
    climb_accel: float = 0.6
    tilt_rate: float = math.radians(10.0)
    tilt_accel: float = math.radians(20.0)
    max_tilt: float = math.radians(60.0)
    min_altitude: float = 0.0
    condition_limit: float = 1e3
    min_separation: float | None = None

    def __post_init__(self) -> None:
        for name in ("speed", "accel", "turn_rate", "turn_accel", "size_rate", "size_accel",
                     "min_size", "max_size", "workspace", "climb_rate", "climb_accel",
                     "tilt_rate", "tilt_accel", "max_tilt", "condition_limit"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PilotLimits.{name}: expected a positive finite number, "
                                 f"got {value!r}")
        if not math.isfinite(self.min_altitude):
            raise ValueError(f"PilotLimits.min_altitude: expected a finite number of metres, "
                             f"got {self.min_altitude!r}")
        if self.max_tilt >= math.pi / 2:
            raise ValueError("PilotLimits.max_tilt: expected less than 90 deg (pi/2 rad): at "
                             "+-90 deg pitch the cluster's yaw and roll are not separable")
        if self.min_size >= self.max_size:
            raise ValueError("PilotLimits.min_size: expected less than max_size")
        sep = self.min_separation
        if sep is not None and not (math.isfinite(sep) and sep >= 0):
            raise ValueError(f"PilotLimits.min_separation: expected a non-negative finite "
                             f"number of metres or None, got {sep!r}")


def _length_mask(cl: Cluster) -> NDArray[np.bool_]:
    return np.array([k == "shape" and u == "m" for k, u in zip(cl.kinds, cl.units, strict=True)])


#: Largest angle a setpoint may name, rad (+-360 deg); larger ones are refused, not wrapped.
MAX_SETPOINT_ANGLE = 2.0 * math.pi


def check_setpoint(cl: Cluster, C: ArrayLike, limits: PilotLimits, *,
                   min_separation: float = 0.0) -> NDArray[np.float64]:
    """Validate a full cluster setpoint; return it with angles wrapped to (-pi, pi].

    Parameters
    ----------
    cl : Cluster
        The cluster the setpoint is for.
    C : array_like
        Every cluster variable, SI units (metres, radians).
    limits : PilotLimits
        Workspace, size and conditioning bounds.
    min_separation : float
        Smallest distance between two robots' centres the setpoint may ask for, m.

    Raises
    ------
    ValueError
        Naming the variable: not finite, an angle beyond +-360 deg (refused rather than
        wrapped: a value that large is a typo or a unit mistake), a position outside the
        workspace, a cluster centre below ``min_altitude`` (3-D), a length beyond
        ``max_size``, a pose the cluster cannot take (``forward(inverse(C)) != C``, for
        example a negative size), one too close to a singularity, or one that puts two
        robots closer than ``min_separation`` (naming them).

    Examples
    --------
    >>> import clusterspace
    >>> cl = clusterspace.cluster("triangle3")
    >>> C = [0, 0, 0, 0, 0, 0, 10, 10, 0.0]  # beta = 0: robots 2 and 3 on one point
    >>> check_setpoint(cl, C, PilotLimits(), min_separation=0.5)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: setpoint: robots 2 and 3 would be 0 m apart; expected at least 0.5 m ...
    """
    C = np.array(C, dtype=float)
    if C.shape != (cl.size,):
        raise ValueError(f"setpoint: expected {cl.size} values, got shape {C.shape}")
    for i, name in enumerate(cl.cluster_vars):
        if not math.isfinite(C[i]):
            raise ValueError(f"setpoint {name}: expected a finite number, got {C[i]!r}")
    for i in np.flatnonzero(cl.angle_mask):
        if abs(C[i]) > MAX_SETPOINT_ANGLE * (1.0 + 1e-12):
            raise ValueError(f"setpoint {cl.cluster_vars[i]}: expected an angle within "
                             f"+-360 deg, got {math.degrees(C[i]):.6g} deg")
    C[cl.angle_mask] = wrap_angle(C[cl.angle_mask])
    for i, (name, kind) in enumerate(zip(cl.cluster_vars, cl.kinds, strict=True)):
        if kind == "position" and abs(C[i]) > limits.workspace:
            raise ValueError(f"setpoint {name}: expected |{name}| <= {limits.workspace} m, "
                             f"got {C[i]:g}")
    if "zc" in cl.cluster_vars and C[cl.index("zc")] < limits.min_altitude:
        raise ValueError(f"setpoint zc: expected at least {limits.min_altitude:g} m (the "
                         f"minimum altitude of the cluster centre), got {C[cl.index('zc')]:g}")
    lengths = _length_mask(cl)
    for i in np.flatnonzero(lengths):
        if abs(C[i]) > limits.max_size:
            raise ValueError(f"setpoint {cl.cluster_vars[i]}: expected at most "
                             f"{limits.max_size} m, got {C[i]:g}")
    try:
        cond = float(cl.condition(C))
        back = cl.forward(cl.inverse(C))
    except SingularConfigurationError as exc:
        raise ValueError(f"setpoint: singular cluster configuration ({exc})") from None
    if not math.isfinite(cond) or cond > limits.condition_limit:
        raise ValueError(f"setpoint: too close to a singular configuration "
                         f"(cond(J^-1) = {cond:.3g} > {limits.condition_limit:g})")
    err = back - C
    err[cl.angle_mask] = wrap_angle(err[cl.angle_mask])
    bad = np.flatnonzero(np.abs(err) > 1e-6 * (1.0 + np.abs(C)))
    if bad.size:
        name = cl.cluster_vars[int(bad[0])]
        raise ValueError(f"setpoint {name}: {C[bad[0]]:g} is not a pose this cluster can take "
                         f"(it would come back as {back[bad[0]]:g})")
    if min_separation > 0.0 and cl.n > 1:
        # robot positions: the first p (2 planar, 3 spatial) of each robot's m variables
        P = np.asarray(cl.inverse(C), dtype=float).reshape(cl.n, cl.m)[:, :cl.p]
        gaps = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
        gaps[np.diag_indices(cl.n)] = np.inf
        i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        if gaps[i, j] < min_separation:
            i, j = sorted((int(i), int(j)))
            raise ValueError(f"setpoint: robots {i + 1} and {j + 1} would be {gaps[i, j]:.3g} m "
                             f"apart; expected at least {min_separation:g} m (the minimum "
                             f"separation)")
    return C


class Setpoint:
    """Regulation: constant setpoints, zero desired velocity."""

    def __init__(self, C: ArrayLike):
        self.C = np.array(C, dtype=float)
        self._zero = np.zeros_like(self.C)

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.C.copy(), self._zero.copy()


def _approach(v: NDArray, target: NDArray, step: float) -> NDArray:
    """Move vector ``v`` toward ``target`` by at most ``step`` (2-norm)."""
    delta = target - v
    norm = float(np.linalg.norm(delta))
    if norm <= step or norm == 0.0:
        return target.copy()
    return v + delta * (step / norm)


#: The operator's demand axes, in the order :meth:`PilotedMotion.demand` takes them, and the
#: cluster variable each one moves (``grow`` scales every length of the shape together).
PILOT_AXES = ("vx", "vy", "wz", "grow", "vz", "pitch", "roll")
_AXIS_VARIABLE = {"vx": "xc", "vy": "yc", "vz": "zc", "pitch": "pitchc", "roll": "rollc"}


def pilot_axes(cl: Cluster) -> tuple[str, ...]:
    """The demand axes a cluster can be piloted along.

    Every cluster has ``vx``, ``vy`` (its centre east and north), ``wz`` (its heading:
    ``thc`` planar, ``yawc`` in 3-D) and ``grow`` (its lengths, if it has any); a 3-D cluster
    adds ``vz`` (``zc``), and ``pitch`` and ``roll`` where it has ``pitchc`` and ``rollc``.

    Examples
    --------
    >>> import clusterspace
    >>> pilot_axes(clusterspace.cluster("triangle3"))
    ('vx', 'vy', 'wz', 'grow')
    >>> pilot_axes(clusterspace.cluster("line2_4dof"))  # a line has no roll
    ('vx', 'vy', 'wz', 'grow', 'vz', 'pitch')
    """
    names = set(cl.cluster_vars)
    return tuple(a for a in PILOT_AXES
                 if a in ("wz", "grow") or _AXIS_VARIABLE[a] in names)


def heading_variable(cl: Cluster) -> str:
    """The cluster's heading: ``thc`` (planar) or ``yawc`` (3-D)."""
    return "thc" if "thc" in cl.cluster_vars else "yawc"


def _braking_speed(gap: float, accel: float, dt: float) -> float:
    """The fastest approach to a bound ``gap`` away that can still stop there, slowing by
    ``accel * dt`` a step of ``dt`` (the discrete form of ``sqrt(2 accel gap)``)."""
    if gap <= 0.0:
        return 0.0
    step = accel * dt
    return step * (math.sqrt(0.25 + 2.0 * gap / (step * dt)) - 0.5)


class PilotedMotion:
    """A cluster setpoint driven by the operator's cluster-velocity demand.

    The demand (``vx`` east, ``vy`` north, ``wz`` counter-clockwise turn, ``grow`` resize and,
    for 3-D clusters, ``vz`` climb, ``pitch`` and ``roll`` rates of the cluster frame, each in
    [-1, 1]) is scaled by :class:`PilotLimits`; the piloted velocity approaches it no faster
    than the acceleration limits allow, and the setpoint integrates it. Resizing scales every
    length of the shape together (the shape's proportions are kept) while the size stays in
    ``[min_size, max_size]``; the centre's height stays at or above ``min_altitude`` and the
    tilts within ``max_tilt``. The other variables (relative orientations, shape angles) hold
    their values.

    Calling the object with the session time ``t`` advances the integration to ``t`` and
    returns ``(C_des, dC_des)``.
    """

    def __init__(self, cl: Cluster, C0: ArrayLike, limits: PilotLimits, t0: float):
        self.cluster = cl
        self.limits = limits
        self.C = np.array(C0, dtype=float)
        self.dC = np.zeros_like(self.C)
        self._t = float(t0)
        self._ix, self._iy = cl.index("xc"), cl.index("yc")
        self._ith = cl.index(heading_variable(cl))
        names = cl.cluster_vars
        self._iz = cl.index("zc") if "zc" in names else None
        #: Indices of the piloted tilts (pitchc, rollc) the cluster has, with their demand slot.
        self._tilts = [(5 + k, cl.index(v)) for k, v in enumerate(("pitchc", "rollc"))
                       if v in names]
        self._lengths = _length_mask(cl)
        self._demand = np.zeros(len(PILOT_AXES))
        self._v = np.zeros(2)  # piloted translation velocity, m/s (east, north)
        self._w = 0.0  # piloted turn rate, rad/s
        self._s = 0.0  # piloted size rate, m/s
        self._vz = 0.0  # piloted climb rate, m/s
        self._tilt_rates = np.zeros(2)  # piloted pitch and roll rates, rad/s

    def demand(self, vx: float, vy: float, wz: float, grow: float, vz: float = 0.0,
               pitch: float = 0.0, roll: float = 0.0) -> None:
        """Set the operator's demand (each in [-1, 1]; values beyond are clipped).

        Axes the cluster does not have (``vz``, ``pitch``, ``roll`` of a planar cluster) move
        nothing.
        """
        d = np.clip(np.array([vx, vy, wz, grow, vz, pitch, roll], dtype=float), -1.0, 1.0)
        self._demand = np.where(np.isfinite(d), d, 0.0)

    def _pose_indices(self) -> list[int]:
        out = [self._ix, self._iy, self._ith]
        if self._iz is not None:
            out.append(self._iz)
        return out + [i for _, i in self._tilts]

    def reanchor(self, C: ArrayLike) -> None:
        """Move the piloted pose (``xc``, ``yc``, the heading and, in 3-D, ``zc``, ``pitchc``,
        ``rollc``) to ``C``'s.

        Called when piloting starts again after a stop, with the current estimate: the
        cluster then moves from where it is, never back to where the piloted setpoint had got
        to while the robots were held. The shape keeps its setpoints. Non-finite values of
        ``C`` are ignored.
        """
        C = np.asarray(C, dtype=float)
        for i in self._pose_indices():
            if math.isfinite(C[i]):
                self.C[i] = C[i]
        for i in [self._ith] + [i for _, i in self._tilts]:
            self.C[i] = wrap_angle(self.C[i])

    def stop(self) -> None:
        """Zero the demand and the piloted velocity at once (deadman released)."""
        self._demand[:] = 0.0
        self._v[:] = 0.0
        self._w = 0.0
        self._s = 0.0
        self._vz = 0.0
        self._tilt_rates[:] = 0.0
        self.dC[:] = 0.0

    @property
    def velocity(self) -> tuple[float, float, float, float]:
        """The piloted (vx, vy, wz, size rate) after the limits."""
        return float(self._v[0]), float(self._v[1]), self._w, self._s

    @property
    def rates(self) -> dict[str, float]:
        """Every piloted rate after the limits, by demand axis (SI: m/s, rad/s).

        ``grow`` is the size rate (m/s); ``vz``, ``pitch``, ``roll`` are 0 for a cluster
        without them.
        """
        return {"vx": float(self._v[0]), "vy": float(self._v[1]), "wz": self._w,
                "grow": self._s, "vz": self._vz, "pitch": float(self._tilt_rates[0]),
                "roll": float(self._tilt_rates[1])}

    def _size(self) -> float:
        if not self._lengths.any():
            return 0.0
        return float(np.max(np.abs(self.C[self._lengths])))

    @staticmethod
    def _ramp(rate: float, target: float, step: float) -> float:
        return float(_approach(np.array([rate]), np.array([target]), step)[0])

    def advance(self, t: float) -> None:
        """Integrate the piloted setpoint up to time ``t``."""
        dt = float(t) - self._t
        if dt <= 0.0:
            return
        self._t = float(t)
        lim = self.limits
        d = self._demand
        target_v = d[:2] * lim.speed
        if np.linalg.norm(target_v) > lim.speed:  # diagonal stick: cap the speed, not each axis
            target_v *= lim.speed / np.linalg.norm(target_v)
        self._v = _approach(self._v, target_v, lim.accel * dt)
        self._w = self._ramp(self._w, d[2] * lim.turn_rate, lim.turn_accel * dt)
        self._s = self._ramp(self._s, d[3] * lim.size_rate, lim.size_accel * dt)
        size = self._size()
        if size > 0.0:
            # The size may not leave [min_size, max_size]: clip the rate at the bounds.
            new = size + self._s * dt
            if new > lim.max_size or new < lim.min_size:
                new = min(max(new, lim.min_size), lim.max_size)
                self._s = (new - size) / dt if abs(new - size) > 1e-12 else 0.0
        dC = np.zeros_like(self.C)
        if self._iz is not None:
            z = self.C[self._iz]
            target = d[4] * lim.climb_rate
            if target < 0.0:  # brake ahead of the floor within the acceleration limit
                target = max(target, -_braking_speed(z - lim.min_altitude, lim.climb_accel,
                                                      dt))
            self._vz = self._ramp(self._vz, target, lim.climb_accel * dt)
            if z + self._vz * dt < lim.min_altitude and self._vz < 0.0:
                # the floor: descend no further (a centre already below it may only climb)
                self._vz = max(lim.min_altitude - z, 0.0) / dt if z > lim.min_altitude else 0.0
            dC[self._iz] = self._vz
        for slot, i in self._tilts:
            k = slot - 5
            a = float(self.C[i])
            target = d[slot] * lim.tilt_rate
            if target != 0.0 and math.copysign(1.0, target) == math.copysign(1.0, a):
                # tilting further out: brake ahead of max_tilt within the acceleration limit
                room = _braking_speed(lim.max_tilt - abs(a), lim.tilt_accel, dt)
                target = math.copysign(min(abs(target), room), target)
            rate = self._ramp(float(self._tilt_rates[k]), target, lim.tilt_accel * dt)
            new = a + rate * dt
            if abs(new) > lim.max_tilt and abs(new) > abs(a):
                # tilt no further than max_tilt (one already beyond it may only come back)
                rate = (math.copysign(lim.max_tilt, new) - a) / dt if abs(a) < lim.max_tilt \
                    else 0.0
            self._tilt_rates[k] = rate
            dC[i] = rate
        dC[self._ix], dC[self._iy] = self._v
        dC[self._ith] = self._w
        if size > 0.0:
            dC[self._lengths] = self.C[self._lengths] * (self._s / size)
        self.C = self.C + dC * dt
        for i in [self._ith] + [i for _, i in self._tilts]:
            self.C[i] = wrap_angle(self.C[i])
        self.dC = dC

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        self.advance(t)
        return self.C.copy(), self.dC.copy()


class PausableMotion:
    """The scenario's trajectory on its own clock, with pause and resume.

    ``motion(t - offset)`` while running; while paused, the point reached at the pause with zero
    velocity (the cluster regulates there). Resuming continues from that point.
    """

    def __init__(self, motion: Motion, t_start: float, start_at: float = 0.0):
        self.motion = motion
        self.offset = float(t_start) - float(start_at)
        self.paused_at: float | None = None

    @property
    def paused(self) -> bool:
        return self.paused_at is not None

    def pause(self, t: float) -> None:
        if self.paused_at is None:
            self.paused_at = float(t)

    def resume(self, t: float) -> None:
        if self.paused_at is not None:
            self.offset += float(t) - self.paused_at
            self.paused_at = None

    def trajectory_time(self, t: float) -> float:
        """The trajectory's own time at session time ``t``."""
        return (self.paused_at if self.paused_at is not None else float(t)) - self.offset

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        C, dC = self.motion(self.trajectory_time(t))
        C = np.array(C, dtype=float)
        if self.paused_at is not None:
            return C, np.zeros_like(C)
        return C, np.array(dC, dtype=float)
