"""Plausibility checks on robot state arriving over the network.

A message that fails any check is *rejected*: it is reported (a :class:`Rejection`) and never
reaches the estimator, and it does not feed the watchdog, so a robot that sends only garbage
goes silent in the watchdog's eyes. The checks:

- every number finite (positions, quaternion, velocities, covariances, stamp);
- the stamp: nanoseconds below 1e9, not later than the receiver's clock plus
  ``future_tolerance``, not older than ``max_age``, and strictly after the last accepted stamp
  of the same topic (DDS best effort may reorder or duplicate);
- the position (``(x, y)``, or ``(x, y, z)`` of a 3-D robot): within ``max_coordinate`` of
  the origin, and not jumping from the last
  accepted one by more than ``max_speed * dt + max_jump`` (``max_jump`` covers sensor noise);
- speeds: ``|v| <= max_speed`` and ``|omega| <= max_turn_rate`` (3-D robots: ``v`` is the
  norm of the 3-D linear velocity; ``omega`` the yaw rate of a 4-DOF robot, the norm of a
  6-DOF robot's angular velocity);
- the quaternion: norm within 10 % of 1 (ROS does not normalise, but a zero or scaled
  quaternion is a bug upstream);
- covariances: finite, symmetric, non-negative diagonal; all zeros is allowed (ROS's "unknown"
  for odometry), and so is a first element of -1 where ROS uses it for "not provided"
  (``sensor_msgs/Imu``);
- a ``NavSatFix`` must have a fix (``status >= 0``) and a latitude/longitude in range.

This module decides what is plausible; it holds no control math.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PlausibilityLimits", "Rejection", "StateValidator"]


@dataclass(frozen=True)
class PlausibilityLimits:
    """Bounds beyond which a state message is absurd (SI units)."""

    max_speed: float = 2.0
    """|v| above this (m/s) is rejected; also bounds position jumps."""
    max_turn_rate: float = 2.0 * math.pi
    """|omega| above this (rad/s) is rejected."""
    max_jump: float = 10.0
    """Allowed position change beyond ``max_speed * dt`` between accepted messages (m)."""
    max_coordinate: float = 1.0e5
    """Positions farther than this from the local origin are rejected (m)."""
    future_tolerance: float = 0.5
    """A stamp may lead the receiver's clock by this much (clock skew), s."""
    max_age: float = 5.0
    """A stamp older than this on arrival is rejected, s."""

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_turn_rate", "max_jump", "max_coordinate",
                     "future_tolerance", "max_age"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite number, got {value}")


@dataclass(frozen=True)
class Rejection:
    """A state message that was refused, and why."""

    robot: int
    topic: str
    t: float
    """Receiver time (the plant's clock, s) when it arrived."""
    reason: str

    def __str__(self) -> str:
        return f"t={self.t:.3f}s robot {self.robot} {self.topic}: rejected ({self.reason})"


def _finite(values: Sequence[float]) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def check_covariance(cov: Sequence[float], size: int, allow_unknown_marker: bool) -> str | None:
    """``None`` if ``cov`` is a plausible row-major ``size x size`` covariance, else a reason."""
    a = np.asarray(cov, dtype=float)
    if a.size != size * size:
        return f"covariance has {a.size} elements, expected {size * size}"
    if not np.all(np.isfinite(a)):
        return "covariance is not finite"
    if allow_unknown_marker and a[0] == -1.0:
        return None
    m = a.reshape(size, size)
    scale = max(1.0, float(np.max(np.abs(m))))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-9 * scale):
        return "covariance is not symmetric"
    if np.any(np.diag(m) < 0.0):
        return "covariance has a negative variance"
    return None


@dataclass
class _TopicState:
    stamp: float | None = None
    position: tuple[float, ...] | None = None


@dataclass
class StateValidator:
    """Checks state messages per robot and topic; remembers what it accepted.

    Parameters
    ----------
    limits : PlausibilityLimits
        The bounds.
    """

    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    _last: dict[tuple[int, str], _TopicState] = field(default_factory=dict, repr=False)

    def check(
        self,
        robot: int,
        topic: str,
        *,
        now_wall: float,
        stamp: tuple[int, int] | None,
        position: tuple[float, ...] | None = None,
        quaternion: tuple[float, float, float, float] | None = None,
        speeds: tuple[float, float] | None = None,
        covariances: Sequence[tuple[Sequence[float], int, bool]] = (),
        fix_status: int | None = None,
        latlon: tuple[float, float] | None = None,
    ) -> str | None:
        """``None`` if the message is plausible (and remember it), else the reason.

        Parameters
        ----------
        robot, topic : int, str
            Which robot and which of its topics (state is tracked per pair).
        now_wall : float
            The receiver's wall clock, s since the epoch.
        stamp : (sec, nanosec) or None
            The header stamp.
        position : (x, y) or (x, y, z), optional
            ENU position, m (after any geodetic conversion); 3-D robots give ``z`` too.
        quaternion : (x, y, z, w), optional
        speeds : (v, omega), optional
            Speed (m/s, norm of the linear velocity) and turn rate (rad/s; for 6-DOF robots
            the norm of the angular velocity).
        covariances : sequence of (values, size, allow_unknown_marker)
        fix_status : int, optional
            ``NavSatStatus.status``.
        latlon : (lat, lon), optional
            Degrees.
        """
        lim = self.limits
        key = (robot, topic)
        prev = self._last.get(key, _TopicState())
        if latlon is not None:
            lat, lon = latlon
            if not _finite(latlon):
                return "latitude/longitude not finite"
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return f"latitude/longitude out of range ({lat}, {lon})"
        if fix_status is not None and fix_status < 0:
            return "no GPS fix (status < 0)"
        t_msg = None
        if stamp is not None:
            sec, nanosec = stamp
            if not 0 <= nanosec < 1_000_000_000:
                return f"bad stamp: nanosec {nanosec} out of [0, 1e9)"
            t_msg = sec + 1e-9 * nanosec
            if t_msg > now_wall + lim.future_tolerance:
                return f"bad stamp: {t_msg - now_wall:.3f} s in the future"
            if t_msg < now_wall - lim.max_age:
                return f"stale stamp: {now_wall - t_msg:.3f} s old"
            if prev.stamp is not None and t_msg <= prev.stamp:
                return "stamp not after the previous accepted one (reordered or duplicate)"
        if position is not None:
            if not _finite(position):
                return "position not finite"
            pos = tuple(float(c) for c in position)
            r = math.sqrt(sum(c * c for c in pos))
            if r > lim.max_coordinate:
                return f"position {r:.3g} m from the origin (> {lim.max_coordinate:g})"
            if prev.position is not None and len(prev.position) == len(pos):
                dt = (t_msg - prev.stamp) if (t_msg is not None and prev.stamp is not None) else 1.0
                bound = lim.max_speed * max(dt, 0.0) + lim.max_jump
                jump = math.dist(pos, prev.position)
                if jump > bound:
                    return f"position jumped {jump:.3g} m in {dt:.3g} s (bound {bound:.3g} m)"
        if quaternion is not None:
            if not _finite(quaternion):
                return "orientation not finite"
            norm = math.sqrt(sum(c * c for c in quaternion))
            if abs(norm - 1.0) > 0.1:
                return f"orientation quaternion norm {norm:.3g} (expected 1)"
        if speeds is not None:
            if not _finite(speeds):
                return "velocity not finite"
            v, w = abs(float(speeds[0])), abs(float(speeds[1]))
            if v > lim.max_speed:
                return f"|v| = {v:.3g} m/s beyond {lim.max_speed:g}"
            if w > lim.max_turn_rate:
                return f"|omega| = {w:.3g} rad/s beyond {lim.max_turn_rate:g}"
        for values, size, marker in covariances:
            reason = check_covariance(values, size, marker)
            if reason:
                return reason
        # Accepted: remember it.
        state = _TopicState(stamp=t_msg if t_msg is not None else prev.stamp,
                            position=prev.position)
        if position is not None:
            state.position = tuple(float(c) for c in position)
        self._last[key] = state
        return None
