"""Sensor models and measurement records: GPS, compass, wheel odometry.

Measurement records are small frozen dataclasses, one per robot and sample, stamped with the
time ``t`` at which the quantity was *measured* (not received): ``GPSFix``,
``CompassReading``, ``OdometryReading`` and ``PoseReading`` (a full pose, what a ROS
``nav_msgs/Odometry`` gives). All are ENU, SI, radians.

Sensor models sample the true state at their own rate (less the samples lost to ``dropout``, a
probability per sample, and to ``outages``, time windows in which the sensor is silent). Each has
``poll(t, pose, velocity, rng) -> list[Measurement]``: called with the true state at time ``t``
(as often as the simulator likes, typically every integration step), it takes the samples
that are due, and returns the measurements that have *arrived* by ``t`` (sample time plus
``latency_s``). Every random draw comes from the ``numpy.random.Generator`` passed in, so the
same seed and call sequence give the same measurements.

The paper's testbed (Sec. VI): GPS at 5 Hz with 0.95 m CEP, a digital compass at 10 Hz with
+-5 deg accuracy.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Union

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "CEP_TO_SIGMA",
    "GPS",
    "Compass",
    "CompassReading",
    "GPSFix",
    "Measurement",
    "Odometry",
    "OdometryReading",
    "PoseReading",
    "cep_to_sigma",
]

#: For a circular Gaussian with per-axis sigma, CEP (the 50 % radius) = sqrt(2 ln 2) sigma.
CEP_TO_SIGMA = 1.0 / math.sqrt(2.0 * math.log(2.0))  # 1 / 1.1774


def cep_to_sigma(cep_m: float) -> float:
    """Per-axis standard deviation of a circular Gaussian with the given CEP (50 % radius).

    Examples
    --------
    >>> round(cep_to_sigma(0.95), 3)
    0.807
    """
    return cep_m * CEP_TO_SIGMA


@dataclass(frozen=True, slots=True)
class GPSFix:
    """A position fix of one robot: ``(x, y)`` in m, ENU, measured at ``t``."""

    robot: int
    t: float
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class CompassReading:
    """A heading of one robot as ENU yaw (rad, CCW from east), measured at ``t``.

    A real compass gives clockwise-from-north headings: convert with
    :func:`clusterspace.base.compass_to_yaw` where the reading enters.
    """

    robot: int
    t: float
    yaw: float


@dataclass(frozen=True, slots=True)
class OdometryReading:
    """Wheel odometry of one robot: body-frame speed ``v`` (m/s) and turn rate ``omega``
    (rad/s), measured at ``t``; ``vy`` is the lateral speed (0 for differential drive)."""

    robot: int
    t: float
    v: float
    omega: float
    vy: float = 0.0


@dataclass(frozen=True, slots=True)
class PoseReading:
    """A full pose of one robot (``x, y`` m, ``yaw`` rad), as from ``nav_msgs/Odometry``."""

    robot: int
    t: float
    x: float
    y: float
    yaw: float


Measurement = Union[GPSFix, CompassReading, OdometryReading, PoseReading]  # noqa: UP007


def _check_rate(rate_hz: float) -> float:
    if not (isinstance(rate_hz, int | float) and rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate_hz: expected a positive rate, got {rate_hz!r}")
    return float(rate_hz)


def _check_outages(outages) -> tuple[tuple[float, float], ...]:
    out = []
    for k, w in enumerate(outages or ()):
        try:
            a, b = (float(v) for v in w)
        except (TypeError, ValueError):
            raise ValueError(
                f"outages[{k}]: expected a (start, end) pair of times, got {w!r}"
            ) from None
        if not (math.isfinite(a) and b > a):
            raise ValueError(
                f"outages[{k}]: expected a finite start before the end, got ({a!r}, {b!r})"
            )
        out.append((a, b))
    return tuple(sorted(out))


def _check_nonneg(value: float, name: str) -> float:
    if not (isinstance(value, int | float) and value >= 0 and math.isfinite(value)):
        raise ValueError(f"{name}: expected a non-negative number, got {value!r}")
    return float(value)


class _Sampled:
    """Shared scheduling: per-robot sample times, dropouts, outages, latency queue."""

    def __init__(
        self, rate_hz: float, latency_s: float, dropout: float, stagger: bool, outages=()
    ) -> None:
        self.rate_hz = _check_rate(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.latency_s = _check_nonneg(latency_s, "latency_s")
        if not (0.0 <= dropout < 1.0):
            raise ValueError(f"dropout: expected a probability in [0, 1), got {dropout!r}")
        self.dropout = float(dropout)
        self.stagger = bool(stagger)
        self.outages = _check_outages(outages)
        # Next sample time per robot, as Python floats: this loop runs several times per servo
        # tick, and numpy scalar arithmetic would dominate it.
        self._next: list[float] | None = None
        self._queue: list[tuple[float, int, Measurement]] = []
        self._seq = 0

    def reset(self) -> None:
        """Forget the schedule and anything in flight (next poll starts afresh)."""
        self._next = None
        self._queue = []
        self._seq = 0

    def next_event(self) -> float:
        """Earliest time at which a sample is due or a measurement arrives.

        ``-inf`` before the first :meth:`poll` (the schedule starts there), so a simulator can
        skip polling between events: polling earlier than this returns nothing and draws no
        random numbers.

        Examples
        --------
        >>> import numpy as np
        >>> gps = GPS(rate_hz=5, latency_s=0.05, stagger=False)
        >>> gps.next_event()
        -inf
        >>> _ = gps.poll(0.0, np.zeros((1, 3)), None, np.random.default_rng(0))
        >>> gps.next_event()   # the fix taken at 0 arrives at 0.05
        0.05
        """
        if self._next is None:
            return -math.inf
        t = min(self._next)
        if self._queue:
            t = min(t, self._queue[0][0])
        return t

    def _make(self, i: int, t: float, pose, velocity, rng) -> Measurement:
        raise NotImplementedError

    def silent(self, t: float) -> bool:
        """True if ``t`` falls in one of the :attr:`outages` windows ``[start, end)``.

        Examples
        --------
        >>> gps = GPS(outages=[(10.0, 15.0)])
        >>> gps.silent(9.9), gps.silent(10.0), gps.silent(15.0)
        (False, True, False)
        """
        for a, b in self.outages:
            if a <= t < b:
                return True
        return False

    def poll(
        self,
        t: float,
        pose: ArrayLike,
        velocity: ArrayLike | None,
        rng: np.random.Generator,
    ) -> list[Measurement]:
        """Sample what is due at ``t`` and return what has arrived by ``t``.

        Parameters
        ----------
        t : float
            Current time, s.
        pose : array_like, shape (n, 3)
            True poses at ``t``.
        velocity : array_like, shape (n, 3), optional
            True body-frame velocities ``(vx, vy, omega)`` (needed by odometry).
        rng : numpy.random.Generator
            Source of every random draw.
        """
        P = pose
        shape = getattr(P, "shape", ())
        if not (type(P) is np.ndarray and len(shape) == 2 and shape[1] == 3 and shape[0]
                and P.dtype == np.float64):
            # (the simulated plant passes (n, 3) float arrays: checked by the cheap test above)
            P = np.asarray(pose, dtype=float)
            if P.ndim == 1 and P.size % 3 == 0:
                P = P.reshape(-1, 3)
            if P.shape[1:] != (3,) or P.shape[0] == 0:
                raise ValueError(f"pose: expected shape (n, 3) or (3 n,), got {np.shape(pose)}")
        nxt = self._next
        if nxt is None or len(nxt) != P.shape[0]:
            # unsynchronised receivers: a random phase per robot (from the seeded generator)
            n = P.shape[0]
            phase = rng.uniform(0.0, self.period, n) if self.stagger else np.zeros(n)
            nxt = self._next = (t + phase).tolist()
        due = t + 1e-9
        out: list[Measurement] = []
        queue = self._queue
        # Without latency (and nothing in flight) a sample arrives as it is taken: straight to
        # the output, in the order the queue would give (arrival t, then sequence); this saves
        # a heap push and pop per sample in the simulator's polling loop.
        direct = self.latency_s == 0.0 and not queue
        period, dropout, outages = self.period, self.dropout, self.outages
        for i, next_i in enumerate(nxt):
            while next_i <= due:
                next_i += period
                nxt[i] = next_i
                if next_i <= due:
                    continue  # polled too rarely: one sample per poll, the rest are missed
                if outages and self.silent(t):
                    continue  # a silent sensor takes no sample (and draws nothing)
                if dropout > 0 and rng.random() < dropout:
                    continue
                m = self._make(i, t, P, velocity, rng)
                if direct:
                    out.append(m)
                else:
                    heapq.heappush(queue, (t + self.latency_s, self._seq, m))
                self._seq += 1
        while queue and queue[0][0] <= due:
            out.append(heapq.heappop(queue)[2])
        return out


class GPS(_Sampled):
    """GPS receivers, one per robot: position fixes with circular Gaussian noise.

    Parameters
    ----------
    rate_hz : float
        Fix rate (paper: 5 Hz).
    cep_m : float
        Circular error probable, m (paper: 0.95 m): half of the fixes fall within this radius
        of the truth. Per-axis sigma = ``cep_m / 1.1774`` (0.81 m for the paper).
    latency_s : float
        Delay between measurement and arrival, s.
    dropout : float
        Probability that a fix is lost, independently per fix.
    stagger : bool
        Give each receiver a random phase (unsynchronised receivers).
    outages : sequence of (start, end)
        Time windows ``[start, end)``, s, in which every receiver is silent (a GPS outage:
        under trees or a bridge, a jammer); samples due then are lost.

    Examples
    --------
    >>> import numpy as np
    >>> gps = GPS(rate_hz=5, cep_m=0.95)
    >>> rng = np.random.default_rng(1)
    >>> fixes = []
    >>> for k in range(11):
    ...     fixes += gps.poll(k * 0.1, np.zeros((2, 3)), None, rng)
    >>> len(fixes), {f.robot for f in fixes}   # 5 Hz for 1 s, two robots
    (10, {0, 1})
    """

    def __init__(
        self,
        rate_hz: float = 5.0,
        cep_m: float = 0.95,
        latency_s: float = 0.0,
        dropout: float = 0.0,
        *,
        stagger: bool = True,
        outages: Sequence[tuple[float, float]] = (),
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages)
        self.cep_m = _check_nonneg(cep_m, "cep_m")
        self.sigma = cep_to_sigma(self.cep_m)

    def _make(self, i, t, P, velocity, rng) -> GPSFix:
        x, y, _ = P[i].tolist()
        if self.sigma > 0:
            # two scalar draws: the same numbers as one draw of size 2, as Python floats
            # (cheaper than a 2-element array, several times a tick); sigma *
            # standard_normal() is numpy's normal(0, sigma), which computes 0 + sigma z from
            # the same draw, at half the call cost
            x += self.sigma * rng.standard_normal()
            y += self.sigma * rng.standard_normal()
        return GPSFix(i, t, x, y)


class Compass(_Sampled):
    """Digital compasses, one per robot: yaw with Gaussian noise (and an optional bias).

    Parameters
    ----------
    rate_hz : float
        Reading rate (paper: 10 Hz).
    sigma_rad : float
        Standard deviation of the noise, rad. The paper quotes +-5 deg; the default takes
        that as one sigma (5 deg = 0.0873 rad).
    bias_rad : float
        Constant offset added to every reading (a miscalibrated compass), rad.
    latency_s, dropout, stagger, outages
        As for :class:`GPS`.

    Examples
    --------
    >>> import numpy as np
    >>> c = Compass(sigma_rad=0.0, stagger=False)
    >>> [r.yaw for r in c.poll(0.0, [[0, 0, 1.0]], None, np.random.default_rng(0))]
    [1.0]
    """

    def __init__(
        self,
        rate_hz: float = 10.0,
        sigma_rad: float = math.radians(5.0),
        latency_s: float = 0.0,
        dropout: float = 0.0,
        *,
        bias_rad: float = 0.0,
        stagger: bool = True,
        outages: Sequence[tuple[float, float]] = (),
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages)
        self.sigma_rad = _check_nonneg(sigma_rad, "sigma_rad")
        self.bias_rad = float(bias_rad)

    def _make(self, i, t, P, velocity, rng) -> CompassReading:
        noise = self.sigma_rad * rng.standard_normal() if self.sigma_rad > 0 else 0.0
        yaw = float(P[i, 2]) + self.bias_rad + noise
        return CompassReading(i, t, float(math.pi - ((math.pi - yaw) % (2 * math.pi))))


class Odometry(_Sampled):
    """Wheel odometry, one per robot: measured body-frame speed and turn rate.

    ``v_meas = scale * v + N(0, sigma_v)``, ``omega_meas = omega + omega_bias +
    N(0, sigma_omega)``; ``vy`` likewise with ``sigma_v`` (0 for differential drive).

    Parameters
    ----------
    rate_hz : float
        Reading rate (encoders are read fast; default 20 Hz).
    sigma_v : float
        Speed noise, m/s.
    sigma_omega : float
        Turn-rate noise, rad/s.
    scale : float
        Speed scale factor (wheel radius error), 1 = exact.
    omega_bias : float
        Turn-rate bias, rad/s (unequal wheels).
    latency_s, dropout, stagger, outages
        As for :class:`GPS`.

    Examples
    --------
    >>> import numpy as np
    >>> odo = Odometry(sigma_v=0.0, sigma_omega=0.0, stagger=False)
    >>> r = odo.poll(0.0, np.zeros((1, 3)), [[0.5, 0.0, 0.1]], np.random.default_rng(0))[0]
    >>> (r.v, r.omega)
    (0.5, 0.1)
    """

    def __init__(
        self,
        rate_hz: float = 20.0,
        sigma_v: float = 0.02,
        sigma_omega: float = 0.02,
        latency_s: float = 0.0,
        dropout: float = 0.0,
        *,
        scale: float = 1.0,
        omega_bias: float = 0.0,
        stagger: bool = True,
        outages: Sequence[tuple[float, float]] = (),
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages)
        self.sigma_v = _check_nonneg(sigma_v, "sigma_v")
        self.sigma_omega = _check_nonneg(sigma_omega, "sigma_omega")
        self.scale = float(scale)
        self.omega_bias = float(omega_bias)

    def _make(self, i, t, P, velocity, rng) -> OdometryReading:
        if velocity is None:
            raise ValueError("velocity: odometry needs the true body velocities (n, 3)")
        V = np.asarray(velocity, dtype=float).reshape(-1, 3)
        nv, nvy = rng.normal(0.0, self.sigma_v, 2) if self.sigma_v > 0 else (0.0, 0.0)
        nw = self.sigma_omega * rng.standard_normal() if self.sigma_omega > 0 else 0.0
        vy = float(self.scale * V[i, 1] + nvy) if V[i, 1] != 0.0 else 0.0
        return OdometryReading(
            i, t, float(self.scale * V[i, 0] + nv), float(V[i, 2] + self.omega_bias + nw), vy
        )
