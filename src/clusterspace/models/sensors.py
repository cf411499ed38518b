"""Sensor models and measurement records: GPS, compass, wheel odometry.

Measurement records are small frozen dataclasses, one per robot and sample, stamped with the
time ``t`` at which the quantity was *measured* (not received): ``GPSFix``,
``CompassReading``, ``OdometryReading`` and ``PoseReading`` (a full pose, what a ROS
``nav_msgs/Odometry`` gives). All are ENU, SI, radians.

Sensor models sample the true state at their own rate (less the samples lost to ``dropout``, a
probability per sample, and to ``outages``, time windows in which the sensor is silent). Each has
``poll_batch(t, pose, velocity, rng) -> list[MeasurementBatch]``: called with the true state of
all ``n`` robots at time ``t`` (as often as the simulator likes, typically every integration
step), it takes the samples that are due, for all robots at once, and returns the batches that
have *arrived* by ``t`` (sample time plus ``latency_s``); ``poll`` returns the same as per-robot
records. Every random draw comes from the ``numpy.random.Generator`` passed in, so the same seed
and call sequence give the same measurements.

The paper's testbed (Sec. VI): GPS at 5 Hz with 0.95 m CEP, a digital compass at 10 Hz with
+-5 deg accuracy.

Beyond white noise, each sensor has the errors real ones show (all off by default, so the
defaults are the paper's white-noise model; docs/sensors.md gives the models and sources):
GPS a time-correlated error (:class:`GaussMarkov`), partly common to every receiver; the
compass a heading-dependent deviation (hard and soft iron) and local magnetic disturbances;
odometry a wheel-base (turn-rate scale) error and time-correlated wheel slip.

The sampling arithmetic (which robots are due, their noisy values) runs in small numba-compiled
kernels (``backend="auto"``, the default, when numba is installed and ``CLUSTERSPACE_JIT`` is
not ``0``) or in plain numpy (``backend="numpy"``, the reference): the same measurements
either way, from the same random draws in the same order (the draws themselves always come
from the numpy Generator).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import wrap_angle, wrap_angle_float

__all__ = [
    "CEP_TO_SIGMA",
    "GPS",
    "Compass",
    "CompassReading",
    "FieldSample",
    "GPSFix",
    "GaussMarkov",
    "Measurement",
    "MeasurementBatch",
    "Odometry",
    "OdometryReading",
    "PoseReading",
    "batches_of",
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


@dataclass(frozen=True, slots=True)
class FieldSample:
    """A scalar field's value (a concentration, a temperature, a depth) measured by one robot
    at its position at ``t`` (:class:`clusterspace.models.fields.FieldSensor`). Estimators
    ignore it; a field-seeking motion (:mod:`clusterspace.control.navigation`) reads it."""

    robot: int
    t: float
    value: float


Measurement = Union[  # noqa: UP007
    GPSFix, CompassReading, OdometryReading, PoseReading, FieldSample]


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


def _check_finite(value: float, name: str) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value)):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def _check_pair(value, name: str) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a pair of numbers, got {value!r}") from None
    return _check_finite(a, f"{name}[0]"), _check_finite(b, f"{name}[1]")


def _check_disturbances(items) -> tuple[tuple[float, float, float, float], ...]:
    out = []
    for k, d in enumerate(items or ()):
        try:
            x, y, radius, peak = d
        except (TypeError, ValueError):
            raise ValueError(f"disturbances[{k}]: expected (x, y, radius_m, peak_rad), got "
                             f"{d!r}") from None
        x, y, peak = (_check_finite(v, f"disturbances[{k}]") for v in (x, y, peak))
        if not (isinstance(radius, int | float) and 0 < radius < math.inf):
            raise ValueError(f"disturbances[{k}]: expected a positive finite radius_m, got "
                             f"{radius!r}")
        out.append((x, y, float(radius), peak))
    return tuple(out)


#: The kinds the estimators read, as their code in a batch's packed form and their values per
#: row (:attr:`MeasurementBatch.packed`).
_PACKED_KINDS: dict[type, tuple[float, int]] = {
    GPSFix: (0.0, 2), CompassReading: (1.0, 1), PoseReading: (2.0, 3),
    OdometryReading: (3.0, 3)}
_NOT_READ = np.zeros(0)  # the packed form of a kind the estimators do not read


@dataclass(frozen=True, slots=True, eq=False)
class MeasurementBatch:
    """Measurements of one kind taken at one time ``t`` by several robots, as arrays.

    What the simulated sensors produce (one batch per sensor and sample time, for every robot
    that took a sample then): the estimators take batches and per-robot records alike. A batch
    is a record of what was measured: its arrays are not to be changed once it is made (its
    packed form is taken then).

    Attributes
    ----------
    kind : type
        The record type each row stands for: :class:`GPSFix`, :class:`CompassReading`,
        :class:`OdometryReading` or :class:`PoseReading`.
    t : float
        Time the samples were measured at, s.
    robot : ndarray of int, shape (m,)
        Robot indices, each at most once.
    values : ndarray, shape (m, k)
        One row per robot: the record's fields after ``robot`` and ``t``, in order
        (``(x, y)``, ``(yaw,)``, ``(v, omega, vy)`` or ``(x, y, yaw)``).
    packed : ndarray or None
        The batch as the estimators' compiled kernels read it, made once where the batch is
        made (so that a servo tick hands its batches over as one row, a join of their bytes,
        whatever their number): one float row ``(kind code, t, m, robot indices, values row by
        row)``; empty for an empty batch or a kind the estimators do not read (a
        :class:`FieldSample`); None when ``robot`` is not one integer index per row of
        ``values`` of the kind's width (the estimators then say what is wrong).

    Examples
    --------
    >>> import numpy as np
    >>> b = MeasurementBatch(GPSFix, 0.5, np.array([0, 2]), np.array([[1.0, 2.0], [3.0, 4.0]]))
    >>> b.records()
    [GPSFix(robot=0, t=0.5, x=1.0, y=2.0), GPSFix(robot=2, t=0.5, x=3.0, y=4.0)]
    >>> b.packed.tolist()
    [0.0, 0.5, 2.0, 0.0, 2.0, 1.0, 2.0, 3.0, 4.0]
    """

    kind: type
    t: float
    robot: NDArray[np.intp]
    values: NDArray[np.float64]
    packed: NDArray[np.float64] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "packed", _packed_batch(self.kind, self.t, self.robot,
                                                         self.values))

    def __len__(self) -> int:
        return len(self.robot)

    def records(self) -> list[Measurement]:
        """The batch as per-robot records, in row order."""
        t, kind = self.t, self.kind
        return [kind(i, t, *row) for i, row in zip(self.robot.tolist(), self.values.tolist(),
                                                  strict=True)]


def _packed_batch(kind: type, t: float, robot: NDArray, values: NDArray
                  ) -> NDArray[np.float64] | None:
    """:attr:`MeasurementBatch.packed` of these fields (robot indices as floats: exact below
    2**53; indices that name no robot are the reader's to refuse)."""
    code = _PACKED_KINDS.get(kind)
    if code is None:
        return _NOT_READ
    try:
        m = robot.size
        if not m:
            return _NOT_READ
        if (robot.dtype.kind not in "iu" or robot.ndim != 1
                or values.shape != (m, code[1])):
            return None
        # (one list for a few robots, the sensors' common case, is cheaper than array copies)
        if m <= 8:
            # (float64 always: readers join these arrays' bytes, _stream)
            return np.array([code[0], t, m, *robot.tolist(), *values.ravel().tolist()],
                            dtype=np.float64)
        out = np.empty(3 + m * (1 + code[1]))
        out[:3] = (code[0], t, m)
        out[3:3 + m] = robot
        out[3 + m:] = values.ravel()
        return out
    except (AttributeError, TypeError, ValueError):
        return None  # (not arrays, or t not a number: the readers say what is wrong)


def batches_of(measurements: Iterable[Measurement | MeasurementBatch],
               kinds: Iterable[type] | None = None) -> list[MeasurementBatch]:
    """Measurements as batches, in the same order: batches pass through, and consecutive
    per-robot records of one kind and stamp (each robot once) become one batch.

    ``kinds``: the record types to keep (a reader's own: an estimator passes the kinds it
    fuses, so a :class:`FieldSample` beside the fixes is left to whoever reads it); None keeps
    every kind.

    Examples
    --------
    >>> bs = batches_of([GPSFix(0, 0.0, 1.0, 2.0), GPSFix(1, 0.0, 3.0, 4.0),
    ...                  CompassReading(0, 0.0, 0.5), GPSFix(0, 0.0, 5.0, 6.0)])
    >>> [(b.kind.__name__, b.robot.tolist()) for b in bs]
    [('GPSFix', [0, 1]), ('CompassReading', [0]), ('GPSFix', [0])]
    """
    out: list[MeasurementBatch] = []
    run: list[Measurement] = []
    seen: set[int] = set()

    def flush() -> None:
        if run:
            kind = type(run[0])
            fields = _FIELDS[kind]
            out.append(MeasurementBatch(
                kind, run[0].t, np.array([m.robot for m in run], dtype=np.intp),
                np.array([[getattr(m, f) for f in fields] for m in run], dtype=float)
                .reshape(len(run), len(fields)),
            ))
            run.clear()
            seen.clear()

    keep = None if kinds is None else frozenset(kinds)
    for m in measurements:
        if type(m) is MeasurementBatch:
            flush()
            if keep is None or m.kind in keep:
                out.append(m)
            continue
        if type(m) not in _FIELDS:
            raise ValueError(f"measurements: expected sensor records, got {type(m).__name__}")
        if keep is not None and type(m) not in keep:
            continue
        if not isinstance(m.robot, int | np.integer) or isinstance(m.robot, bool):
            raise ValueError(f"measurement robot: expected an integer index, got {m.robot!r}")
        if run and (type(m) is not type(run[0]) or m.t != run[0].t or m.robot in seen):
            flush()
        run.append(m)
        seen.add(m.robot)
    flush()
    return out


#: The value fields of each record type, in the order of a batch's ``values`` columns.
_FIELDS: dict[type, tuple[str, ...]] = {
    GPSFix: ("x", "y"),
    CompassReading: ("yaw",),
    OdometryReading: ("v", "omega", "vy"),
    PoseReading: ("x", "y", "yaw"),
    FieldSample: ("value",),
}


class GaussMarkov:
    """First-order Gauss-Markov processes (exponentially correlated noise), sampled exactly at
    irregular times.

    Each of ``n`` channels is an independent stationary process of ``width`` components with
    standard deviation ``sigma`` and autocorrelation ``exp(-|dt| / tau_s)``: the solution of
    ``dx = -x / tau dt + sigma sqrt(2 / tau) dW``. A channel sampled at ``t`` after its last
    sample at ``t0`` moves as ``x = phi x0 + sigma sqrt(1 - phi^2) w`` with
    ``phi = exp(-(t - t0) / tau)`` and ``w ~ N(0, 1)``: the exact transition for any gap, so
    the statistics do not depend on when or how often it is sampled. A channel's first sample
    is drawn from the stationary law ``N(0, sigma^2)``. ``tau_s = inf`` gives a random constant
    (drawn at the first sample, then held).

    Parameters
    ----------
    sigma : float
        Standard deviation of each component, >= 0 (0: always zero, no draws).
    tau_s : float
        Correlation time, s, > 0 (``inf`` allowed).
    width : int
        Components per channel (2 for a horizontal position error).

    Examples
    --------
    >>> import numpy as np
    >>> gm = GaussMarkov(sigma=1.0, tau_s=60.0, width=2)
    >>> rng = np.random.default_rng(0)
    >>> x0 = gm.sample(0.0, np.array([0, 1]), 2, rng)   # two channels, first samples
    >>> x1 = gm.sample(0.1, np.array([0, 1]), 2, rng)   # 0.1 s later: almost the same
    >>> bool(np.abs(x1 - x0).max() < 0.2)
    True
    """

    def __init__(self, sigma: float, tau_s: float, width: int = 1) -> None:
        self.sigma = _check_nonneg(sigma, "sigma")
        if not (isinstance(tau_s, int | float) and tau_s > 0):
            raise ValueError(f"tau_s: expected a positive correlation time (s), got {tau_s!r}")
        self.tau_s = float(tau_s)
        if not (isinstance(width, int) and width >= 1):
            raise ValueError(f"width: expected a positive integer, got {width!r}")
        self.width = width
        self.reset()

    def reset(self) -> None:
        """Forget every channel's state (the next samples are first samples)."""
        self._x = np.zeros((0, self.width))
        self._t = np.zeros(0)

    def sample(self, t: float, idx: NDArray[np.intp], n: int,
               rng: np.random.Generator) -> NDArray[np.float64]:
        """The values of channels ``idx`` (each at most once) at time ``t``, shape
        ``(len(idx), width)``, out of ``n`` channels; one ``standard_normal((len(idx),
        width))`` draw (none when ``sigma`` is 0)."""
        m = len(idx)
        if self.sigma == 0.0:
            return np.zeros((m, self.width))
        if len(self._t) != n:
            self._x = np.zeros((n, self.width))
            self._t = np.full(n, -math.inf)
        z = rng.standard_normal((m, self.width))
        last = self._t[idx]
        with np.errstate(invalid="ignore"):
            phi = np.where(np.isfinite(last), np.exp(-(t - last) / self.tau_s), 0.0)
        x = phi[:, None] * self._x[idx] + (self.sigma * np.sqrt(1.0 - phi * phi))[:, None] * z
        self._x[idx] = x
        self._t[idx] = t
        return x


class _Sampled:
    """Shared scheduling: per-robot sample times, dropouts, outages, latency queue.

    Every robot's schedule is an array entry; one :meth:`poll_batch` samples all robots that
    are due with a few numpy calls (one batch per sample time), whatever their number.
    """

    def __init__(
        self, rate_hz: float, latency_s: float, dropout: float, stagger: bool, outages=(),
        backend: str = "auto",
    ) -> None:
        from clusterspace.models.rollout import family_backend

        self._kernels = family_backend(backend, "sensors", _SENSOR_KERNELS)
        self.backend: str = "numpy" if self._kernels is None else "numba"
        """Which sampling arithmetic runs: ``"numba"`` (compiled kernels) or ``"numpy"``
        (the reference). The measurements and the random draws are the same."""
        if self._kernels is not None:
            _warm_up(self._kernels)
        self.rate_hz = _check_rate(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.latency_s = _check_nonneg(latency_s, "latency_s")
        if not (0.0 <= dropout < 1.0):
            raise ValueError(f"dropout: expected a probability in [0, 1), got {dropout!r}")
        self.dropout = float(dropout)
        self.stagger = bool(stagger)
        self.outages = _check_outages(outages)
        self._next: NDArray[np.float64] | None = None  # next sample time per robot
        self._next_min = -math.inf
        # batches in flight, in arrival order (one latency per sensor: arrivals are FIFO)
        self._queue: deque[tuple[float, MeasurementBatch]] = deque()

    def reset(self) -> None:
        """Forget the schedule, anything in flight and the correlated errors' states (next
        poll starts afresh)."""
        self._next = None
        self._next_min = -math.inf
        self._queue = deque()
        for process in self._processes():
            process.reset()

    def _processes(self) -> tuple[GaussMarkov, ...]:
        """The sensor's time-correlated error processes (reset with it)."""
        return ()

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
        t = self._next_min
        if self._queue:
            t = min(t, self._queue[0][0])
        return t

    def _values(self, t: float, idx: NDArray[np.intp], P: NDArray[np.float64], velocity,
                rng: np.random.Generator) -> NDArray[np.float64]:
        """The ``values`` rows of the robots ``idx`` sampled at ``t`` (true state ``P``)."""
        raise NotImplementedError

    kind: type = GPSFix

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
        """Sample what is due at ``t`` and return what has arrived by ``t``, per robot.

        :meth:`poll_batch` as per-robot records (in arrival order, then robot order).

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
        return [m for b in self.poll_batch(t, pose, velocity, rng) for m in b.records()]

    def poll_batch(
        self,
        t: float,
        pose: ArrayLike,
        velocity: ArrayLike | None,
        rng: np.random.Generator,
    ) -> list[MeasurementBatch]:
        """Sample what is due at ``t`` and return the batches that have arrived by ``t``.

        Parameters as :meth:`poll`. Each robot whose sample time has come takes one sample
        (a robot polled too rarely misses the samples in between), unless the sensor is in
        an outage window or the sample drops out (probability ``dropout``, drawn per
        sample); the samples taken are one batch, delivered ``latency_s`` later. Random draws,
        in order: the dropouts of the due robots (if ``dropout > 0``), then the noise of the
        samples kept, robot by robot.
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
            nxt = self._next = t + phase
            self._next_min = float(nxt.min())
        due = t + 1e-9
        queue = self._queue
        if self._next_min <= due:
            if self._kernels is not None:
                # (arrays are made here and filled there: that is cheaper than returning them)
                idx = np.empty(len(nxt), dtype=np.intp)
                m, self._next_min = self._kernels["_due_robots"](nxt, due, self.period, idx)
                idx = idx[:m]
            else:
                idx = np.flatnonzero(nxt <= due)
                # one sample per robot and poll; the schedule steps on by whole periods (added
                # one at a time, so that sample times are the same floats whatever the poll
                # pattern)
                late = idx
                while late.size:
                    nxt[late] += self.period
                    late = late[nxt[late] <= due]
                self._next_min = float(nxt.min())
            if self.outages and self.silent(t):
                idx = idx[:0]  # a silent sensor takes no sample (and draws nothing)
            if self.dropout > 0 and idx.size:
                idx = idx[rng.random(idx.size) >= self.dropout]
            if idx.size:
                batch = MeasurementBatch(self.kind, t, idx,
                                         self._values(t, idx, P, velocity, rng))
                queue.append((t + self.latency_s, batch))
        out: list[MeasurementBatch] = []
        while queue and queue[0][0] <= due:
            out.append(queue.popleft()[1])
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
    correlated_sigma_m : float
        Per-axis standard deviation of the time-correlated error, m (0, the default: white
        noise only, the paper's model). Real receivers' errors (satellite orbits and clocks,
        the ionosphere and troposphere, multipath) drift over minutes rather than changing
        from fix to fix.
    correlation_time_s : float
        Its correlation time, s (a first-order Gauss-Markov process, :class:`GaussMarkov`;
        ``inf``: a random offset held for the whole run).
    common_fraction : float
        The share of its variance common to every receiver, in [0, 1]: the correlation of two
        receivers' correlated errors (nearby receivers see the same satellites through the
        same atmosphere, which is why relative positions are better known than absolute
        ones). The common part is one process; each receiver adds its own.
    backend : {"auto", "numba", "numpy"}
        The sampling arithmetic: numba-compiled kernels or the numpy reference (see the
        module docstring); the choice made is :attr:`backend`.

    Notes
    -----
    A fix is ``truth + white + common + own``: the white part ``N(0, sigma^2)`` per axis from
    ``cep_m``, the common and own parts Gauss-Markov processes of standard deviations
    ``correlated_sigma_m * sqrt(common_fraction)`` and ``correlated_sigma_m *
    sqrt(1 - common_fraction)``. Random draws per batch of ``m`` fixes, in order: the white
    noise ``(m, 2)``, then (if there is a correlated error) the common part ``(1, 2)`` and each
    receiver's own ``(m, 2)``, each only where its standard deviation is not 0.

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
        correlated_sigma_m: float = 0.0,
        correlation_time_s: float = 120.0,
        common_fraction: float = 0.0,
        backend: str = "auto",
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages, backend)
        self.cep_m = _check_nonneg(cep_m, "cep_m")
        self.sigma = cep_to_sigma(self.cep_m)
        self.correlated_sigma_m = _check_nonneg(correlated_sigma_m, "correlated_sigma_m")
        if not (isinstance(common_fraction, int | float) and 0.0 <= common_fraction <= 1.0):
            raise ValueError(f"common_fraction: expected a fraction in [0, 1], got "
                             f"{common_fraction!r}")
        self.common_fraction = float(common_fraction)
        if not (isinstance(correlation_time_s, int | float) and correlation_time_s > 0):
            raise ValueError(f"correlation_time_s: expected a positive time (s), got "
                             f"{correlation_time_s!r}")
        self.correlation_time_s = float(correlation_time_s)
        sig, rho, tau = self.correlated_sigma_m, self.common_fraction, self.correlation_time_s
        self._common = GaussMarkov(sig * math.sqrt(rho), tau, width=2)
        self._own = GaussMarkov(sig * math.sqrt(1.0 - rho), tau, width=2)

    kind = GPSFix

    def _processes(self) -> tuple[GaussMarkov, ...]:
        return (self._common, self._own)

    def _values(self, t, idx, P, velocity, rng) -> NDArray[np.float64]:
        # (x, y) noise robot by robot: sigma * standard_normal is numpy's normal(0, sigma)
        Z = rng.standard_normal((idx.size, 2)) if self.sigma > 0 else _NO_NOISE
        if self._kernels is not None:
            xy = np.empty((idx.size, 2))
            self._kernels["_gps_values"](_contiguous(P), idx, self.sigma, Z, xy)
        else:
            xy = P[idx, :2]
            if self.sigma > 0:
                xy = xy + self.sigma * Z
        if self.correlated_sigma_m > 0:
            xy = (xy + self._common.sample(t, _ONE_CHANNEL, 1, rng)
                  + self._own.sample(t, idx, P.shape[0], rng))
        return xy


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
    hard_iron_rad : (float, float)
        Amplitudes ``(a1, b1)`` of the one-cycle deviation ``a1 cos(yaw) + b1 sin(yaw)``, rad:
        the error a magnetized part of the robot (a hard-iron field turning with it) adds.
    soft_iron_rad : (float, float)
        Amplitudes ``(a2, b2)`` of the two-cycle deviation ``a2 cos(2 yaw) + b2 sin(2 yaw)``,
        rad: the error of magnetically soft material near the sensor (soft iron).
    disturbances : sequence of (x, y, radius_m, peak_rad)
        Local magnetic disturbances fixed in the world (steel structures, buried pipes,
        power lines): a robot at distance ``r`` from ``(x, y)`` reads an extra
        ``peak_rad * exp(-r^2 / (2 radius_m^2))``.
    latency_s, dropout, stagger, outages, backend
        As for :class:`GPS`.

    Notes
    -----
    A reading is ``wrap(yaw + bias + deviation(yaw) + disturbance(x, y) + noise)`` at the true
    pose: the classical deviation curve of a ship's compass (a constant, one- and two-cycle
    terms; here in ENU yaw rather than clockwise heading) plus a field of local anomalies.
    One random draw per reading (the noise), as without these errors.

    Examples
    --------
    >>> import numpy as np
    >>> c = Compass(sigma_rad=0.0, stagger=False)
    >>> [r.yaw for r in c.poll(0.0, [[0, 0, 1.0]], None, np.random.default_rng(0))]
    [1.0]
    >>> c = Compass(sigma_rad=0.0, stagger=False, hard_iron_rad=(0.1, 0.0))
    >>> [round(r.yaw, 6) for r in c.poll(0.0, [[0, 0, 0.0]], None, np.random.default_rng(0))]
    [0.1]
    """

    def __init__(
        self,
        rate_hz: float = 10.0,
        sigma_rad: float = math.radians(5.0),
        latency_s: float = 0.0,
        dropout: float = 0.0,
        *,
        bias_rad: float = 0.0,
        hard_iron_rad: tuple[float, float] = (0.0, 0.0),
        soft_iron_rad: tuple[float, float] = (0.0, 0.0),
        disturbances: Sequence[tuple[float, float, float, float]] = (),
        stagger: bool = True,
        outages: Sequence[tuple[float, float]] = (),
        backend: str = "auto",
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages, backend)
        self.sigma_rad = _check_nonneg(sigma_rad, "sigma_rad")
        self.bias_rad = _check_finite(bias_rad, "bias_rad")
        self.hard_iron_rad = _check_pair(hard_iron_rad, "hard_iron_rad")
        self.soft_iron_rad = _check_pair(soft_iron_rad, "soft_iron_rad")
        self.disturbances = _check_disturbances(disturbances)
        self._deviates = bool(any(self.hard_iron_rad) or any(self.soft_iron_rad)
                              or self.disturbances)

    kind = CompassReading

    def deviation(self, pose: ArrayLike) -> NDArray[np.float64]:
        """The systematic error of a reading at each true pose: bias, hard- and soft-iron
        deviation and local disturbances (rad, not wrapped), shape ``(n,)``.

        Examples
        --------
        >>> c = Compass(bias_rad=0.01, soft_iron_rad=(0.02, 0.0), disturbances=[(0, 0, 1, 0.1)])
        >>> [round(v, 4) for v in c.deviation([[0.0, 0.0, 0.0], [9.0, 0.0, 0.0]]).tolist()]
        [0.13, 0.03]
        """
        P = np.asarray(pose, dtype=float).reshape(-1, 3)
        return self._offsets(np.arange(P.shape[0]), P)

    def _offsets(self, idx: NDArray[np.intp], P: NDArray[np.float64]) -> NDArray[np.float64]:
        if not self._deviates:
            return np.full(idx.size, self.bias_rad)
        yaw = P[idx, 2]
        (a1, b1), (a2, b2) = self.hard_iron_rad, self.soft_iron_rad
        off = self.bias_rad + (a1 * np.cos(yaw) + b1 * np.sin(yaw)
                               + a2 * np.cos(2.0 * yaw) + b2 * np.sin(2.0 * yaw))
        for x0, y0, radius, peak in self.disturbances:
            r2 = (P[idx, 0] - x0) ** 2 + (P[idx, 1] - y0) ** 2
            off = off + peak * np.exp(-r2 / (2.0 * radius * radius))
        return off

    def _values(self, t, idx, P, velocity, rng) -> NDArray[np.float64]:
        offset = self._offsets(idx, P)
        if self._kernels is not None:
            Z = rng.standard_normal(idx.size) if self.sigma_rad > 0 else _NO_NOISE_1D
            out = np.empty((idx.size, 1))
            self._kernels["_compass_values"](_contiguous(P), idx, self.sigma_rad, offset, Z, out)
            return out
        noise = self.sigma_rad * rng.standard_normal(idx.size) if self.sigma_rad > 0 else 0.0
        yaw = P[idx, 2] + offset + noise
        return wrap_angle(yaw).reshape(-1, 1)


class Odometry(_Sampled):
    """Wheel odometry, one per robot: measured body-frame speed and turn rate.

    ``v_meas = scale (1 + slip) v + N(0, sigma_v)``, ``omega_meas = turn_scale omega +
    omega_bias + N(0, sigma_omega)``; ``vy`` likewise with ``sigma_v`` (0 for differential
    drive).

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
        Constant turn-rate bias, rad/s (counter-clockwise positive).
    turn_scale : float
        Turn-rate scale factor, 1 = exact: a differential drive's wheel-base error (the
        effective wheel base over the one the odometry assumes).
    slip_sigma : float
        Standard deviation of wheel slip, a relative speed error (0.02: 2 %), 0 = none: the
        wheels' travel that does not move the robot (or the ground that moves it without
        them), changing with the surface.
    slip_time_s : float
        Correlation time of the slip, s (a first-order Gauss-Markov process per robot,
        :class:`GaussMarkov`).
    latency_s, dropout, stagger, outages, backend
        As for :class:`GPS`.

    Notes
    -----
    A reading is ``v = scale (1 + slip) v_true + noise``, ``vy`` likewise (for robots that
    move sideways), ``omega = turn_scale omega_true + omega_bias + noise``. The systematic
    errors: ``scale`` (the wheel radius), ``turn_scale`` (an uncertain wheel base, one of the
    two dominant errors of differential-drive odometry that Borenstein and Feng measure) and
    ``omega_bias`` (a constant turn-rate offset; the other dominant one, unequal wheel
    diameters, gives a turn error proportional to speed and is not modelled here). Random
    draws per batch of ``m`` readings: the noise ``(m, k)`` as before, then the slip
    ``(m, 1)`` if ``slip_sigma`` is not 0.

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
        turn_scale: float = 1.0,
        slip_sigma: float = 0.0,
        slip_time_s: float = 2.0,
        stagger: bool = True,
        outages: Sequence[tuple[float, float]] = (),
        backend: str = "auto",
    ) -> None:
        super().__init__(rate_hz, latency_s, dropout, stagger, outages, backend)
        self.sigma_v = _check_nonneg(sigma_v, "sigma_v")
        self.sigma_omega = _check_nonneg(sigma_omega, "sigma_omega")
        self.scale = _check_finite(scale, "scale")
        self.omega_bias = _check_finite(omega_bias, "omega_bias")
        self.turn_scale = _check_finite(turn_scale, "turn_scale")
        self.slip_sigma = _check_nonneg(slip_sigma, "slip_sigma")
        if not (isinstance(slip_time_s, int | float) and slip_time_s > 0):
            raise ValueError(f"slip_time_s: expected a positive time (s), got {slip_time_s!r}")
        self.slip_time_s = float(slip_time_s)
        self._slip = GaussMarkov(self.slip_sigma, self.slip_time_s, width=1)

    kind = OdometryReading

    def _processes(self) -> tuple[GaussMarkov, ...]:
        return (self._slip,)

    def _values(self, t, idx, P, velocity, rng) -> NDArray[np.float64]:
        if velocity is None:
            raise ValueError("velocity: odometry needs the true body velocities (n, 3)")
        V = velocity
        if not (type(V) is np.ndarray and V.dtype == np.float64 and V.ndim == 2
                and V.flags.c_contiguous):
            V = np.ascontiguousarray(velocity, dtype=float).reshape(-1, 3)
        m = idx.size
        # per robot, in order: speed and lateral noise (if sigma_v), turn-rate noise
        k = (2 if self.sigma_v > 0 else 0) + (1 if self.sigma_omega > 0 else 0)
        Z = rng.standard_normal((m, k)) if k else np.zeros((m, 0))
        # each reading's speed factor: the scale, with this moment's slip
        speed = np.full(m, self.scale)
        if self.slip_sigma > 0:
            speed = speed * (1.0 + self._slip.sample(t, idx, P.shape[0], rng)[:, 0])
        if self._kernels is not None:
            if V.shape[1:] != (3,) or V.shape[0] < P.shape[0]:
                raise ValueError(f"velocity: expected shape (n, 3), got {np.shape(velocity)}")
            out = np.empty((m, 3))
            self._kernels["_odometry_values"](V, idx, self.sigma_v, self.sigma_omega, speed,
                                              self.turn_scale, self.omega_bias, Z, out)
            return out
        V = V.reshape(-1, 3)[idx]
        zero = np.zeros(m)
        nv, nvy = (self.sigma_v * Z[:, 0], self.sigma_v * Z[:, 1]) if self.sigma_v > 0 else (
            zero, zero)
        nw = self.sigma_omega * Z[:, k - 1] if self.sigma_omega > 0 else zero
        vy = np.where(V[:, 1] != 0.0, speed * V[:, 1] + nvy, 0.0)
        return np.column_stack([speed * V[:, 0] + nv,
                                self.turn_scale * V[:, 2] + self.omega_bias + nw, vy])


# ----------------------------------------------------------------------------- compiled path
# The sampling arithmetic as plain loops in the subset of Python that numba compiles: the
# compiled backend of the sensors (the numpy code in the methods above is the reference
# tests/test_compiled_models.py compares it with). The random draws stay with the numpy
# Generator, in the same calls and order (a Generator handed to compiled code costs more to
# pass than these kernels take to run).

_NO_NOISE = np.zeros((0, 2))
_NO_NOISE_1D = np.zeros(0)
_ONE_CHANNEL = np.zeros(1, dtype=np.intp)


def _contiguous(P: NDArray[np.float64]) -> NDArray[np.float64]:
    return P if P.flags.c_contiguous else np.ascontiguousarray(P)


_WARM: set[int] = set()


def _warm_up(kernels: dict) -> None:
    """Run each sensor kernel once on tiny inputs of the types polls pass, so that numba
    compiles (or loads from its cache) at construction, not in a (real-time) loop's first
    poll; once per family."""
    if id(kernels) in _WARM:
        return
    P, idx, Z = np.zeros((1, 3)), np.zeros(1, dtype=np.intp), np.zeros((1, 3))
    kernels["_due_robots"](np.zeros(1), -1.0, 1.0, np.empty(1, dtype=np.intp))
    kernels["_gps_values"](P, idx, 1.0, Z[:, :2].copy(), np.empty((1, 2)))
    kernels["_compass_values"](P, idx, 1.0, np.zeros(1), np.zeros(1), np.empty((1, 1)))
    kernels["_odometry_values"](P, idx, 1.0, 1.0, np.ones(1), 1.0, 0.0, Z, np.empty((1, 3)))
    _WARM.add(id(kernels))


def _due_robots(nxt, due, period, idx):
    """The robots whose sample time ``nxt`` is at or before ``due``, in index order, written
    to ``idx[:m]``; each stepped on by whole periods past ``due`` (in place). Returns ``m``
    and the new earliest sample time."""
    n = nxt.shape[0]
    m = 0
    first = math.inf
    for i in range(n):
        if nxt[i] <= due:
            idx[m] = i
            m += 1
            while nxt[i] <= due:
                nxt[i] += period
        if nxt[i] < first:
            first = nxt[i]
    return m, first


def _gps_values(P, idx, sigma, Z, out):
    """GPS._values: ``P[idx, :2] + sigma Z`` (no noise without ``sigma``), into ``out``."""
    m = idx.shape[0]
    for j in range(m):
        i = idx[j]
        if sigma > 0:
            out[j, 0] = P[i, 0] + sigma * Z[j, 0]
            out[j, 1] = P[i, 1] + sigma * Z[j, 1]
        else:
            out[j, 0] = P[i, 0]
            out[j, 1] = P[i, 1]


def _compass_values(P, idx, sigma, offset, Z, out):
    """Compass._values: ``wrap(P[idx, 2] + offset + sigma Z)`` into ``out`` (m, 1), with
    ``offset`` (m,) each reading's systematic error."""
    m = idx.shape[0]
    for j in range(m):
        noise = sigma * Z[j] if sigma > 0 else 0.0
        out[j, 0] = wrap_angle_float(P[idx[j], 2] + offset[j] + noise)


def _odometry_values(V, idx, sigma_v, sigma_omega, speed, turn_scale, omega_bias, Z, out):
    """Odometry._values: rows ``(v, omega, vy)`` into ``out`` from the body velocities
    ``V[idx]``, each reading's speed factor ``speed`` (m,) and the standard normal draws
    ``Z`` (speed and lateral noise if ``sigma_v``, then turn rate)."""
    m = idx.shape[0]
    k = Z.shape[1]
    for j in range(m):
        i = idx[j]
        nv = sigma_v * Z[j, 0] if sigma_v > 0 else 0.0
        nvy = sigma_v * Z[j, 1] if sigma_v > 0 else 0.0
        nw = sigma_omega * Z[j, k - 1] if sigma_omega > 0 else 0.0
        out[j, 0] = speed[j] * V[i, 0] + nv
        out[j, 1] = turn_scale * V[i, 2] + omega_bias + nw
        out[j, 2] = speed[j] * V[i, 1] + nvy if V[i, 1] != 0.0 else 0.0


_SENSOR_KERNELS = (wrap_angle_float, _due_robots, _gps_values, _compass_values,
                   _odometry_values)
