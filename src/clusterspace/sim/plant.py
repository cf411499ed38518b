"""The Plant interface, and the simulated plant.

A :class:`Plant` is whatever the loop drives: simulated robots here, robots over ROS 2
(issue 5), a replay. The :class:`~clusterspace.sim.Session` calls, once per servo tick at time
``t``::

    measurements = plant.sense(t)          # everything that arrived up to t
    R_true = plant.true_poses()            # (n, 3) or None
    plant.actuate(t, commands)             # (n, k) robot commands, held until the next call
    plant.advance(t + dt)                  # sim: integrate to t + dt; real: wait until then

:class:`SimulatedPlant` integrates the robot models (``clusterspace.models.robots``) at a fine
internal step (zero-order hold on the commands between servo ticks) and samples every sensor
at its own rate on its own clock, from one seeded ``numpy.random.Generator``; measurements
with latency are delivered when they arrive, not when they were taken.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Plant", "SimulatedPlant"]


@runtime_checkable
class Plant(Protocol):
    """What the servo loop drives. All arrays ENU, SI, radians."""

    n: int

    def sense(self, t: float) -> list[Any]:
        """Measurements (``clusterspace.models.sensors`` records) that arrived up to ``t``,
        each returned once, in arrival order."""
        ...

    def actuate(self, t: float, commands: NDArray[np.float64]) -> None:
        """Send ``(n, k)`` robot commands at time ``t``; they hold until the next call."""
        ...

    def advance(self, t_next: float) -> None:
        """Simulated: integrate to ``t_next``. Real: return at (wall) time ``t_next``."""
        ...

    def true_poses(self) -> NDArray[np.float64] | None:
        """True ``(n, 3)`` poses ``(x, y, yaw)`` now, or None when unknown (real robots)."""
        ...

    def close(self) -> None:
        """Stop the robots and release resources; idempotent."""
        ...


class SimulatedPlant:
    """Robot models integrated at a fine step, with sensors sampled at their own rates.

    Parameters
    ----------
    robots : object
        A robot model from ``clusterspace.models.robots`` for all ``n`` robots at once:
        ``robots.step(commands, dt)`` advances them under ``(n, k)`` commands, ``robots.poses``
        is the ``(n, 3)`` true pose array and ``robots.velocities`` (optional) their body
        velocities ``(n, 2)`` (v, omega) used by odometry.
    sensors : sequence
        Sensor models from ``clusterspace.models.sensors``: each has ``rate_hz`` and
        ``measure(t, poses, velocities, rng) -> list`` of measurement records, and an optional
        ``latency_s``.
    rng : numpy.random.Generator
        The one source of randomness (seeded by the scenario).
    internal_step : float
        Integration step, s; each servo period is split into equal steps no longer than this.
    t0 : float
        Start time, s.
    """

    def __init__(
        self,
        robots: Any,
        sensors: Sequence[Any],
        rng: np.random.Generator,
        *,
        internal_step: float = 0.005,
        t0: float = 0.0,
    ) -> None:
        if not internal_step > 0:
            raise ValueError(f"internal_step: expected a positive step, got {internal_step}")
        self.robots = robots
        self.n = int(np.asarray(robots.poses).shape[0])
        self.sensors = list(sensors)
        self.rng = rng
        self.internal_step = float(internal_step)
        self.t = float(t0)
        k = int(getattr(robots, "command_size", 2))
        self._cmd = np.zeros((self.n, k))
        # Each sensor samples on its own clock: sample j at t0 + j / rate.
        self._next_sample = [0 for _ in self.sensors]
        self._t0 = float(t0)
        self._queue: list[tuple[float, int, Any]] = []  # (arrival time, order, measurement)
        self._order = 0
        self._closed = False
        self._sample_due(self.t)

    # -------------------------------------------------------------------- Plant API
    def sense(self, t: float) -> list[Any]:
        self._check_open()
        ready = [m for m in self._queue if m[0] <= t + 1e-12]
        if not ready:
            return []
        self._queue = [m for m in self._queue if m[0] > t + 1e-12]
        ready.sort(key=lambda m: (m[0], m[1]))
        return [m[2] for m in ready]

    def actuate(self, t: float, commands: NDArray[np.float64]) -> None:
        self._check_open()
        cmd = np.asarray(commands, dtype=float)
        if cmd.shape != self._cmd.shape:
            raise ValueError(f"commands: expected shape {self._cmd.shape}, got {cmd.shape}")
        if not np.isfinite(cmd).all():
            raise ValueError("commands: expected finite values")
        self._cmd = cmd.copy()

    def advance(self, t_next: float) -> None:
        self._check_open()
        span = t_next - self.t
        if span < -1e-12:
            raise ValueError(f"t_next: {t_next} is before the plant's time {self.t}")
        if span <= 1e-12:
            return
        steps = max(1, math.ceil(span / self.internal_step - 1e-9))
        h = span / steps
        for _ in range(steps):
            self.robots.step(self._cmd, h)
            self.t += h
            self._sample_due(self.t)
        self.t = float(t_next)

    def true_poses(self) -> NDArray[np.float64]:
        return np.array(self.robots.poses, dtype=float, copy=True)

    def close(self) -> None:
        if not self._closed:
            self._cmd[:] = 0.0
            self._closed = True

    # -------------------------------------------------------------------- internals
    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("plant: closed")

    def _sample_due(self, t: float) -> None:
        poses = None
        for s, sensor in enumerate(self.sensors):
            rate = float(sensor.rate_hz)
            while True:
                ts = self._t0 + self._next_sample[s] / rate
                if ts > t + 1e-9:
                    break
                if poses is None:
                    poses = np.asarray(self.robots.poses, dtype=float)
                    vel = getattr(self.robots, "velocities", None)
                vel_arr = None if vel is None else np.asarray(vel, dtype=float)
                lat = float(getattr(sensor, "latency_s", 0.0) or 0.0)
                for m in sensor.measure(ts, poses, vel_arr, self.rng):
                    self._queue.append((ts + lat, self._order, m))
                    self._order += 1
                self._next_sample[s] += 1
