"""Robot-space estimators: from measurements to estimated robot poses ``R_hat``.

Both estimators share one interface:

- ``est.update(t, measurements) -> R_hat``: take the measurements that arrived by ``t`` (any
  order, any mix of :mod:`~clusterspace.models.sensors` records) and return the robot vector
  ``(x1, y1, th1, ...)`` at time ``t``. Entries of robots not yet seen are NaN (a controller
  given NaN commands zero velocity).
- ``est.ready``: every robot has been seen (position and heading).
- ``est.age(t)``: seconds since each robot's pose was last refreshed by an absolute
  measurement (GPS fix, compass, pose), the older of position and heading; ``inf`` if never.
- ``est.fault(t)``: None while every robot's estimate is fit to control with, else why not,
  naming the robot (``"robot 2: position uncertainty 1.01 m over the 1 m bound (no position
  fix fused for 10.9 s)"``). Each estimator judges by its own settings: the raw one by the age of
  each robot's last fix and heading (``position_timeout``, ``heading_timeout``); the fused one
  by the age of its last heading (``heading_timeout``) and by its own position covariance
  (``max_position_sigma``), so that it coasts through a GPS outage on the compass and the
  commanded velocities (or odometry) for as long as its position is still known well enough.
  The servo loop (:class:`clusterspace.sim.Session`) commands zero velocity while it is not
  None, and resumes when it is again.

:class:`RawEstimator` is what the paper did: the latest fix and the latest compass reading
of each robot, passed through unfiltered. :class:`FusedEstimator` is a per-robot extended
Kalman filter on ``(x, y, yaw)`` that predicts with wheel odometry (or with the commanded
velocities) and corrects with GPS and compass, handling late measurements.

**Backends.** Each estimator's per-tick arithmetic runs in numba-compiled kernels (the
functions at the end of this module, loops over the measurement rows and robots on the state
packed in a few arrays: one compiled call per :meth:`~FusedEstimator.update`, one per
:meth:`~FusedEstimator.command`, one for the common case of :meth:`~FusedEstimator.fault`),
or in plain numpy, the reference the kernels are tested against
(``tests/test_compiled_models.py``). ``backend="auto"`` (the default) takes the compiled one
when numba is installed and ``CLUSTERSPACE_JIT`` is not ``0``. Both fuse every robot's
measurements in the order of their stamps, so their results agree to rounding. Kernels are
compiled on a machine's first use and cached on disk by numba, loaded from there afterwards.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import wrap_angle, wrap_angle_float
from clusterspace.models.rollout import family_backend, inline_when_compiled
from clusterspace.models.sensors import (
    _PACKED_KINDS,
    CompassReading,
    GPSFix,
    Measurement,
    MeasurementBatch,
    OdometryReading,
    PoseReading,
    batches_of,
    cep_to_sigma,
)

__all__ = ["FusedEstimator", "RawEstimator"]

Measurements = Iterable[Measurement | MeasurementBatch]


def _stamp(b: MeasurementBatch) -> float:
    return b.t


def _check_n(n: int) -> int:
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n: expected a positive number of robots, got {n!r}")
    return n


def _check_timeout(name: str, v: float | None) -> float:
    """A timeout in seconds; None means none (infinite)."""
    if v is None:
        return math.inf
    if not (isinstance(v, int | float) and v > 0):
        raise ValueError(f"{name}: expected a positive time in s or None, got {v!r}")
    return float(v)


def _g(x: float) -> str:
    """A number for a message: 3 significant digits, no trailing zeros (1.0 -> '1')."""
    return f"{x:.3g}"


def _never_seen(t_pos: NDArray, t_yaw: NDArray) -> str | None:
    """Why an estimator is not ready: the first robot without a position or a heading."""
    unseen = np.isneginf(t_pos) | np.isneginf(t_yaw)
    if not unseen.any():
        return None
    i = int(np.argmax(unseen))
    if t_pos[i] == -math.inf:
        return f"robot {i + 1}: no position fix yet"
    return f"robot {i + 1}: no heading yet"


def _too_old(t: float, stamps: NDArray, timeout: float, what: str) -> str | None:
    """The robot whose ``what`` is the oldest beyond ``timeout``, as a fault message."""
    i = int(np.argmin(stamps))  # the first of the oldest
    oldest = float(stamps[i])
    if t - oldest <= timeout:
        return None
    return (f"robot {i + 1}: no {what} for {_g(t - oldest)} s, over the "
            f"{_g(timeout)} s {what.split()[0]} timeout")


def _batches(measurements: Measurements, n: int) -> list[MeasurementBatch]:
    """The measurements as batches (:func:`~clusterspace.models.sensors.batches_of`), checked
    (:func:`_check_batches`)."""
    out = batches_of(measurements, _WIDTH)
    _check_batches(out, n)
    return out


def _check_batches(batches: list[MeasurementBatch], n: int) -> None:
    """Each batch's robot indices in ``[0, n)`` and its values one row of the kind's fields
    per robot, else ``ValueError``."""
    for b in batches:
        try:
            float(b.t)
        except (TypeError, ValueError):
            raise ValueError(f"measurement t: expected a number, got {b.t!r}") from None
        r = b.robot
        if r.size and not (r.dtype.kind in "iu" and 0 <= r.min() and r.max() < n):
            bad = r[(r < 0) | (r >= n)] if r.dtype.kind in "iu" else r
            raise ValueError(f"measurement robot: expected an index in [0, {n}), got {bad[0]!r}")
        if r.size and (r.ndim != 1 or b.values.shape != (len(r), _WIDTH[b.kind])):
            raise ValueError(
                f"measurement values: expected shape ({len(r)}, {_WIDTH[b.kind]}) for "
                f"{len(r)} {b.kind.__name__} robots, got {np.shape(b.values)}")


def body_velocities(body_velocity: ArrayLike, n: int) -> NDArray[np.float64]:
    """Commanded body velocities as ``(n, 3)`` (vx, vy, omega), from ``(n, 3)`` or ``(n, 2)``
    (v, omega); else ``ValueError`` naming ``body_velocity``."""
    V = np.asarray(body_velocity, dtype=float)
    if V.shape == (n, 2):
        V = _columns([V[:, 0], np.zeros(n), V[:, 1]])
    if V.shape != (n, 3):
        raise ValueError(f"body_velocity: expected shape ({n}, 3) or ({n}, 2), got {V.shape}")
    return V


def _columns(cols: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Equal-length 1-d arrays as the columns of one (m, k) array (``numpy.column_stack``
    at a third of its call cost; a transposed view)."""
    return np.array(cols).T


def _position_sigma(P: NDArray[np.float64]) -> NDArray[np.float64]:
    """sqrt of the largest eigenvalue of the 2x2 position block of packed covariances
    ``(..., 6)`` (``xx, xy, xth, yy, yth, thth``)."""
    a, b, d = P[..., 0], P[..., 1], P[..., 3]
    return np.sqrt(0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b))


class RawEstimator:
    """The paper's estimator: the latest GPS fix and compass reading of each robot.

    It has no model to bridge a gap with: a robot whose last position fix is older than
    ``position_timeout``, or whose last heading is older than ``heading_timeout``, makes the
    estimate unfit to control with (:meth:`fault`).

    Parameters
    ----------
    n : int
        Number of robots.
    position_timeout : float or None
        Age (s) beyond which a robot's last position fix (GPS or pose) is stale; None: never.
    heading_timeout : float or None
        Age (s) beyond which a robot's last heading (compass or pose) is stale; None: never.
    backend : {"auto", "numba", "numpy"}
        ``"numba"``: :meth:`update` runs a compiled kernel; ``"numpy"``: the plain numpy
        reference it is tested against; ``"auto"`` (default): numba when it is installed and
        ``CLUSTERSPACE_JIT`` is not ``0``. The results are equal. The choice made is
        :attr:`backend`.

    Examples
    --------
    >>> from clusterspace.models.sensors import GPSFix, CompassReading
    >>> est = RawEstimator(1)
    >>> est.update(0.0, [GPSFix(0, 0.0, 1.0, 2.0)]).tolist(), est.ready
    ([1.0, 2.0, nan], False)
    >>> est.fault(0.0)
    'robot 1: no heading yet'
    >>> est.update(0.1, [CompassReading(0, 0.1, 0.5)]).tolist(), est.ready
    ([1.0, 2.0, 0.5], True)
    >>> est.age(0.5).round(3).tolist(), est.fault(0.5)
    ([0.5], None)
    >>> est.fault(1.5)   # the GPS has been silent for 1.5 s
    'robot 1: no position fix for 1.5 s, over the 1 s position timeout'
    """

    def __init__(
        self,
        n: int,
        *,
        position_timeout: float | None = 1.0,
        heading_timeout: float | None = 1.0,
        backend: str = "auto",
    ) -> None:
        self.n = _check_n(n)
        self.position_timeout = _check_timeout("position_timeout", position_timeout)
        self.heading_timeout = _check_timeout("heading_timeout", heading_timeout)
        self._kernels = family_backend(backend, "raw_estimator", _RAW_KERNELS)
        self.backend: str = "numpy" if self._kernels is None else "numba"
        """Which update runs: ``"numba"`` (compiled kernel) or ``"numpy"`` (reference)."""
        self.reset()
        if self._kernels is not None:  # compile (or load from numba's cache) now
            self._kernels["_raw_update_stream"](self._R.reshape(self.n, 3), self._tp,
                                                _NO_STREAM)
            self._kernels["_raw_health"](self._tp, 0.0, 1.0, 1.0)

    def reset(self) -> None:
        """Forget every measurement."""
        self._R = np.full(3 * self.n, np.nan)
        self._R3 = self._R.reshape(self.n, 3)  # (the kernel's view of it)
        self._tp = np.full((self.n, 2), -math.inf)  # stamps of position, heading
        self._t_pos = self._tp[:, 0]
        self._t_yaw = self._tp[:, 1]
        self._ready = False

    def update(self, t: float, measurements: Measurements) -> NDArray[np.float64]:
        """Take the latest (by measurement time) of each kind per robot; return ``R_hat``.

        ``measurements``: per-robot records or batches (or both), in arrival order; of two
        with the same stamp the later one wins.
        """
        if self._kernels is None:
            return self._update_reference(measurements)
        stream = _stream(measurements)
        if stream is None or self._kernels["_raw_update_stream"](self._R3, self._tp, stream):
            _check_batches(batches_of(measurements, _WIDTH), self.n)  # raises, saying which
            raise ValueError("measurement batches: not usable (their t, robot or values are not "
                             "as MeasurementBatch documents them)")
        return self._R.copy()

    def _update_reference(self, measurements: Measurements) -> NDArray[np.float64]:
        """:meth:`update` in numpy (the reference of the compiled kernel)."""
        R = self._R.reshape(self.n, 3)
        t_pos, t_yaw = self._t_pos, self._t_yaw
        for b in _batches(measurements, self.n):
            idx, vals, tm, kind = b.robot, b.values, b.t, b.kind
            if kind is GPSFix:
                ok = (tm >= t_pos[idx]) & np.isfinite(vals).all(axis=1)
                j = idx[ok]
                R[j, :2] = vals[ok]
                t_pos[j] = tm
            elif kind is CompassReading:
                ok = (tm >= t_yaw[idx]) & np.isfinite(vals[:, 0])
                j = idx[ok]
                R[j, 2] = wrap_angle(vals[ok, 0])
                t_yaw[j] = tm
            elif kind is PoseReading:
                ok = (tm >= np.maximum(t_pos[idx], t_yaw[idx])) & np.isfinite(
                    vals[:, 0] + vals[:, 1] + vals[:, 2])
                j = idx[ok]
                R[j, :2] = vals[ok, :2]
                R[j, 2] = wrap_angle(vals[ok, 2])
                t_pos[j] = t_yaw[j] = tm
            # odometry carries no absolute information: the paper's estimator ignores it
        return self._R.copy()

    @property
    def ready(self) -> bool:
        """Every robot has a position and a heading."""
        if not self._ready:  # (once ready, ready until reset: stamps never go back)
            # R entries are set only together with their (finite) stamps
            self._ready = bool(self._tp.min() > -math.inf)
        return self._ready

    def age(self, t: float) -> NDArray[np.float64]:
        """Seconds since each robot's pose was last refreshed (older of position, heading)."""
        return t - np.minimum(self._t_pos, self._t_yaw)

    def max_age(self, t: float) -> float:
        """``age(t).max()``."""
        return t - min(float(self._t_pos.min()), float(self._t_yaw.min()))

    def fault(self, t: float) -> str | None:
        """None if every robot's fix and heading are fresh at ``t``, else why not (the robot
        with the oldest stale input, or the first one not seen yet)."""
        if self._kernels is not None and self._kernels["_raw_health"](
                self._tp, float(t), self.position_timeout, self.heading_timeout):
            return None  # the common case, once per servo tick
        t_pos, t_yaw = self._t_pos, self._t_yaw
        oldest_pos, oldest_yaw = float(t_pos.min()), float(t_yaw.min())
        if oldest_pos == -math.inf or oldest_yaw == -math.inf:
            return _never_seen(t_pos, t_yaw)
        if t - oldest_pos <= self.position_timeout and t - oldest_yaw <= self.heading_timeout:
            return None  # the common case, once per servo tick
        return (_too_old(t, t_pos, self.position_timeout, "position fix")
                or _too_old(t, t_yaw, self.heading_timeout, "heading"))

    def estimate(self) -> NDArray[np.float64]:
        """The current ``R_hat`` (no update)."""
        return self._R.copy()


class FusedEstimator:
    """Per-robot extended Kalman filter: odometry prediction, GPS and compass corrections.

    State per robot: ``(x, y, yaw)`` and its 3x3 covariance. Between measurements the pose is
    propagated with the unicycle/holonomic model driven by the latest body velocity
    ``(v, vy, omega)``: from wheel odometry when the robot has any (recent) odometry, else from
    the commanded velocity given to :meth:`command` (the paper's robots close their velocity
    loop on board, so the command is a fair prediction), else zero. GPS fixes correct
    ``(x, y)``, compass readings (and pose readings) correct ``yaw`` with a wrapped
    innovation. The coupling through the covariance also lets the GPS track correct the
    heading of a moving robot.

    **Coasting through a GPS outage.** Without fixes the filter keeps predicting with the
    compass-corrected heading and the odometry (or commanded) velocities, and its position
    covariance grows. While fixes arrive regularly the random-walk density ``q_xy`` describes
    how far a robot strays between them; over a longer gap the error of the velocity the
    prediction uses is persistent (scale and slip errors, the on-board loop's lag), so its
    effect grows with the gap's length: once the last fix was fused more than ``coast_after``
    ago the position variance also grows by ``coast_sigma_v^2 (T - coast_after)^2`` over a gap
    of ``T`` (per axis; counted from when fixes were fused, so a steady stream of late fixes
    is no gap). The estimate stays fit to control with (:meth:`fault` is None) while
    every robot's one-sigma position uncertainty (:meth:`position_sigma`, the square root of
    the largest eigenvalue of its 2x2 position covariance) is within ``max_position_sigma``,
    and its heading (compass or pose) is younger than ``heading_timeout``. With the defaults
    and the paper's sensors, a GPS outage is coasted through for about 11 s (the example
    below).

    **Late measurements** (GPS latency): the filter keeps a short history of its state; a
    measurement stamped ``t_m`` earlier than the filter time is compared with the state at
    ``t_m`` (the innovation is formed in the past) and the correction is applied to the
    present state. This removes the lag a plain filter would take on.

    Noise parameters (all documented in SI; defaults match the paper's sensors and the
    default :class:`~clusterspace.models.sensors.Odometry`):

    Parameters
    ----------
    n : int
        Number of robots.
    gps_sigma : float
        Per-axis GPS noise, m (default: the paper's 0.95 m CEP / 1.1774 = 0.807 m).
    compass_sigma : float
        Compass noise, rad (default 5 deg).
    odometry_sigma_v, odometry_sigma_omega : float
        Noise of one odometry reading, m/s and rad/s; the prediction adds
        ``(sigma * dt)^2`` per step of ``dt``.
    q_xy : float
        Position process noise density, m^2/s (wheel slip, scale errors; or, without
        odometry, how far the robots stray from their commands).
    q_yaw : float
        Heading process noise density, rad^2/s.
    q_xy_no_input, q_yaw_no_input : float
        The same densities for a robot with neither recent odometry nor a command: the filter
        then assumes it stands still and lets the fixes pull it along (a plain smoother).
    initial_sigma_yaw : float
        Heading uncertainty when a robot is first seen by GPS only, rad.
    odometry_timeout : float
        Odometry older than this (s) is no longer used; the command (or zero) is.
    history_s : float
        How far back late measurements are accepted, s.
    gate_sigma : float or None
        Reject measurements whose normalised innovation exceeds this many sigmas (outliers);
        None: accept all.
    reacquire_after : float or None
        A robot whose position fixes (or headings) have all been rejected by the gate for this
        long (s, from the first of them) is re-acquired: its position (heading) is set to the
        next such measurement, with the sensor's variance. This ends a lost estimate (a robot
        pushed, lifted, or its filter run astray) that the gate alone would keep rejecting
        every measurement for. Meanwhile :meth:`fault` reports a robot whose headings have
        all been rejected for longer than ``heading_timeout`` (its fixes, longer than
        ``position_timeout``), so the loop stops until the estimate is whole again. None:
        never.
    coast_sigma_v : float
        Persistent error of the velocity the prediction uses during a GPS gap, m/s (default
        0.1 m/s, a tenth of the paper robots' top speed: conservative with odometry).
    coast_after : float
        Length of a gap in the fixes (s) beyond which ``coast_sigma_v`` adds up; shorter gaps
        (regular fixes, a few lost ones) are covered by ``q_xy``.
    max_position_sigma : float
        Bound on every robot's one-sigma position uncertainty, m (default 1 m): beyond it the
        estimate is unfit to control with.
    position_timeout : float or None
        Age (s) beyond which a robot's last position fix makes the estimate unfit whatever its
        covariance; None (default): the covariance bound alone decides.
    heading_timeout : float or None
        Age (s) beyond which a robot's last heading (compass or pose) makes the estimate
        unfit; None: never.
    backend : {"auto", "numba", "numpy"}
        ``"numba"``: :meth:`update` and :meth:`command` run compiled kernels (one call each);
        ``"numpy"``: the plain numpy reference they are tested against; ``"auto"``
        (default): numba when it is installed and ``CLUSTERSPACE_JIT`` is not ``0``. The
        results agree to rounding. The choice made is :attr:`backend`. The noise parameters
        are read when the filter is built or :meth:`reset`.

    Examples
    --------
    >>> import numpy as np
    >>> from clusterspace.models.sensors import GPSFix, CompassReading, OdometryReading
    >>> est = FusedEstimator(1)
    >>> R = est.update(0.0, [GPSFix(0, 0.0, 0.0, 0.0), CompassReading(0, 0.0, 0.0)])
    >>> for k in range(1, 11):   # 1 s driving east at 1 m/s, odometry only
    ...     R = est.update(k * 0.1, [OdometryReading(0, k * 0.1, 1.0, 0.0)])
    >>> R.round(3).tolist()
    [0.9, 0.0, 0.0]

    A GPS outage with the compass running: the filter coasts on the heading and the
    commanded velocity until its position uncertainty passes the bound.

    >>> est = FusedEstimator(1)
    >>> for k in range(321):  # 10 Hz, driving east at 0.2 m/s; GPS at 5 Hz until t = 20 s
    ...     t = k * 0.1
    ...     fixes = [GPSFix(0, t, 0.2 * t, 0.0)] if k % 2 == 0 and t < 20.0 else []
    ...     R = est.update(t, [CompassReading(0, t, 0.0), *fixes])
    ...     est.command(t, [[0.2, 0.0, 0.0]])
    ...     if k in (199, 250, 300):
    ...         print(f"{t:.1f} s: sigma {est.position_sigma()[0]:.2f} m, fault {est.fault(t)}")
    19.9 s: sigma 0.13 m, fault None
    25.0 s: sigma 0.45 m, fault None
    30.0 s: sigma 0.94 m, fault None
    >>> est.fault(32.0)
    'robot 1: position uncertainty 1.14 m over the 1 m bound (no position fix fused for 12.2 s)'
    """

    def __init__(
        self,
        n: int,
        *,
        gps_sigma: float = cep_to_sigma(0.95),
        compass_sigma: float = math.radians(5.0),
        odometry_sigma_v: float = 0.02,
        odometry_sigma_omega: float = 0.02,
        q_xy: float = 2e-3,
        q_yaw: float = 1e-4,
        q_xy_no_input: float = 0.3,
        q_yaw_no_input: float = 0.05,
        initial_sigma_yaw: float = math.pi,
        odometry_timeout: float = 0.5,
        history_s: float = 2.0,
        gate_sigma: float | None = 5.0,
        reacquire_after: float | None = 2.0,
        coast_sigma_v: float = 0.1,
        coast_after: float = 1.0,
        max_position_sigma: float = 1.0,
        position_timeout: float | None = None,
        heading_timeout: float | None = 1.0,
        backend: str = "auto",
    ) -> None:
        self.n = _check_n(n)
        self._kernels = family_backend(backend, "fused_estimator", _FUSED_KERNELS)
        self.backend: str = "numpy" if self._kernels is None else "numba"
        """Which update runs: ``"numba"`` (compiled kernels) or ``"numpy"`` (reference)."""
        for name, v in (
            ("gps_sigma", gps_sigma),
            ("compass_sigma", compass_sigma),
            ("initial_sigma_yaw", initial_sigma_yaw),
        ):
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a positive number, got {v!r}")
        for name, v in (
            ("odometry_sigma_v", odometry_sigma_v),
            ("odometry_sigma_omega", odometry_sigma_omega),
            ("q_xy", q_xy),
            ("q_yaw", q_yaw),
            ("q_xy_no_input", q_xy_no_input),
            ("q_yaw_no_input", q_yaw_no_input),
            ("odometry_timeout", odometry_timeout),
            ("history_s", history_s),
            ("coast_sigma_v", coast_sigma_v),
            ("coast_after", coast_after),
        ):
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name}: expected a non-negative number, got {v!r}")
        if gate_sigma is not None and not gate_sigma > 0:
            raise ValueError(f"gate_sigma: expected a positive number or None, got {gate_sigma!r}")
        if reacquire_after is not None and not (reacquire_after >= 0
                                                and math.isfinite(reacquire_after)):
            raise ValueError("reacquire_after: expected a non-negative time in s or None, got "
                             f"{reacquire_after!r}")
        if not (isinstance(max_position_sigma, int | float) and max_position_sigma > 0
                and math.isfinite(max_position_sigma)):
            raise ValueError(
                f"max_position_sigma: expected a positive distance in m, got {max_position_sigma!r}"
            )
        self.gps_var = gps_sigma**2
        self.compass_var = compass_sigma**2
        self.sv2 = odometry_sigma_v**2
        self.sw2 = odometry_sigma_omega**2
        self.q_xy = q_xy
        self.q_yaw = q_yaw
        self.q_xy_no_input = q_xy_no_input
        self.q_yaw_no_input = q_yaw_no_input
        self.initial_var_yaw = initial_sigma_yaw**2
        self.odometry_timeout = odometry_timeout
        self.history_s = history_s
        self.gate2 = None if gate_sigma is None else gate_sigma**2
        self.reacquire_after = math.inf if reacquire_after is None else float(reacquire_after)
        self.coast_var_v = coast_sigma_v**2
        self.coast_after = coast_after
        self.max_position_sigma = float(max_position_sigma)
        self.position_timeout = _check_timeout("position_timeout", position_timeout)
        self.heading_timeout = _check_timeout("heading_timeout", heading_timeout)
        self.reset()
        if self._kernels is not None:
            # compile (or load from numba's cache) now, not in the servo loop's first tick:
            # (on copies of the state, which they would change)
            k, S, F = self._kernels, self._S.copy(), self._F.copy()
            k["_fused_update_kernel"](S, F, self._H.copy(), *_NO_BATCHES, 0.0, self._prm,
                                      np.empty(3 * n))
            k["_fused_command_kernel"](S, F, 0.0, np.zeros((n, 3)), self._prm)
            k["_fused_health"](S, F, 0.0, 1.0, 1.0, 1.0)

    def reset(self) -> None:
        """Forget every measurement."""
        n = self.n
        self._prm = np.array([
            self.gps_var, self.compass_var, self.sv2, self.sw2, self.q_xy, self.q_yaw,
            self.q_xy_no_input, self.q_yaw_no_input, self.initial_var_yaw,
            self.odometry_timeout, self.history_s,
            math.inf if self.gate2 is None else self.gate2, self.coast_var_v, self.coast_after,
            self.reacquire_after])
        # The state of every robot packed in one float row and one flag row (what the compiled
        # kernels take); the reference methods work on the named column views.
        S = np.zeros((n, _NS))
        F = np.zeros((n, _NF), dtype=bool)
        S[:, [_T, _TFIX, _UT, _TPOS, _TYAW, _PRUNE]] = -math.inf
        S[:, [_REJ_POS, _REJ_YAW]] = math.inf  # no run of gated measurements
        S[:, _THM] = math.nan  # no heading's cosine and sine kept
        self._bind_state(S, F)
        self._all = np.arange(n)
        # The compiled path's history: a ring of (t, x, y, yaw) records per robot (its oldest
        # slot and count in _S), grown when one runs short. Slot-major, H[slot, robot]: the
        # robots move in step, so one tick's records of all of them lie side by side (robot-
        # major rings put each robot's in its own cache line: twice the update's time at
        # n = 1000).
        self._H = np.zeros((8, n, 4))
        S[:, _HEAD] = S[:, _COUNT] = 0.0
        # State history for late measurements: a ring of slots, oldest first from _h_start;
        # each slot holds one record (time, pose) for some robots (_hv). A robot's records
        # older than _prune (its last record's time less history_s) are out of its window.
        cap = 8
        self._ht = np.full((cap, n), -math.inf)
        self._hx = np.zeros((cap, n, 3))
        self._hv = np.zeros((cap, n), dtype=bool)
        self._h_start = 0
        self._h_count = 0
        self._last = np.full(n, -1, dtype=np.intp)  # slot of each robot's latest record
        self._seen_all = False

    def _bind_state(self, S: NDArray[np.float64], F: NDArray[np.bool_]) -> None:
        """Make ``S`` (n, 30) and ``F`` (n, 5) the packed state and flags (what the compiled
        kernels take), with the named column views the reference methods and :meth:`fault`
        read. The batched simulator binds each run's rows here to judge its state."""
        self._S, self._F = S, F
        self._x = S[:, _X:_X + 3]  # (x, y, yaw) per robot
        self._has_x = F[:, _HAS_X]
        self._P = S[:, _PC:_PC + 6]  # packed symmetric covariance: xx, xy, xth, yy, yth, thth
        self._t = S[:, _T]  # filter time per robot
        self._t_fix = S[:, _TFIX]  # filter time at which the last fix was fused
        self._u = S[:, _U:_U + 3]  # last odometry (v, vy, omega)
        self._u_t = S[:, _UT]
        self._u_cmd = S[:, _UCMD:_UCMD + 3]  # last command (vx, vy, omega)
        self._has_cmd = F[:, _HAS_CMD]
        self._t_pos = S[:, _TPOS]
        self._t_yaw = S[:, _TYAW]
        # stamp of the first of each robot's current run of gated (rejected) fixes, headings
        self._rej_pos = S[:, _REJ_POS]
        self._rej_yaw = S[:, _REJ_YAW]
        self._has_yaw = F[:, _HAS_YAW]
        self._has_pos = F[:, _HAS_POS]
        # a heading that came before the first position fix, for when that arrives
        self._pend_yaw = S[:, _PEND_YAW]
        self._pend_t = S[:, _PEND_T]
        self._has_pend = F[:, _HAS_PEND]
        self._prune = S[:, _PRUNE]

    def _grow_history(self) -> None:
        """Double the compiled path's history rings (each robot's records from slot 0)."""
        cap, n, _ = self._H.shape
        head = self._S[:, _HEAD].astype(np.intp)
        order = (head + np.arange(cap)[:, None]) % cap  # each robot's records oldest first
        H = np.zeros((2 * cap, n, 4))
        H[:cap] = self._H[order, np.arange(n)]
        self._H = H
        self._S[:, _HEAD] = 0.0

    # ------------------------------------------------------------------ model
    def _predict(self, idx: NDArray[np.intp], t: NDArray[np.float64] | float) -> None:
        """Propagate the robots ``idx`` (each once) to the times ``t``; a robot not yet seen,
        or already at or past its ``t``, only has its filter time raised to ``t``."""
        one_t = np.ndim(t) == 0  # one time for all (a float broadcasts; no array needed)
        t_old = self._t[idx]
        h = t - t_old
        go = (h > 0) & self._has_x[idx]
        if not go.all():
            stay = ~go
            self._t[idx[stay]] = np.maximum(t_old[stay], t if one_t else t[stay])
            if not go.any():
                return
            idx, t_old, h = idx[go], t_old[go], h[go]
            if not one_t:
                t = t[go]
        # the body velocity to predict with, and whether it is known (odometry or command)
        odo = t_old - self._u_t[idx] <= self.odometry_timeout
        u = np.where(odo[:, None], self._u[idx], self._u_cmd[idx])
        known = odo | self._has_cmd[idx]
        v, vy, w = u[:, 0], u[:, 1], u[:, 2]
        X = self._x[idx]
        th = X[:, 2]
        thm = th + 0.5 * w * h
        c, s = np.cos(thm), np.sin(thm)
        dx = (v * c - vy * s) * h
        dy = (v * s + vy * c) * h
        # F = I + [[0,0,-dy],[0,0,dx],[0,0,0]]; P <- F P F^T + Q
        a, b = -dy, dx
        P = self._P[idx]
        pxx, pxy, pxt, pyy, pyt, ptt = P.T
        nxt = pxt + a * ptt
        nyt = pyt + b * ptt
        nxx = pxx + 2 * a * pxt + a * a * ptt
        nxy = pxy + a * pyt + b * pxt + a * b * ptt
        nyy = pyy + 2 * b * pyt + b * b * ptt
        h2 = h * h
        # odometry noise (held reading: error grows with h) plus random-walk densities
        qxy_density = np.where(known, self.q_xy, self.q_xy_no_input)
        qpar = self.sv2 * h2 + qxy_density * h
        qperp = np.where(vy != 0.0, self.sv2 * h2, 0.0) + qxy_density * h
        # speed noise lies along the heading; lateral only the random walk (and vy noise)
        qxx = qpar * c * c + qperp * s * s
        qyy = qpar * s * s + qperp * c * c
        qxy = (qpar - qperp) * c * s
        qtt = self.sw2 * h2 + np.where(known, self.q_yaw, self.q_yaw_no_input) * h
        # a long gap in the fixes: the persistent velocity error adds up (zero for short gaps)
        t_fix = self._t_fix[idx]
        g1 = t - t_fix - self.coast_after
        gap = g1 > 0.0
        if gap.any():
            g0 = t_old - t_fix - self.coast_after
            drift = np.where(gap, self.coast_var_v * (g1 * g1 - np.where(g0 > 0.0, g0 * g0, 0.0)),
                             0.0)
            qxx = qxx + drift
            qyy = qyy + drift
        self._x[idx] = _columns([X[:, 0] + dx, X[:, 1] + dy, wrap_angle(th + w * h)])
        self._P[idx] = _columns([nxx + qxx, nxy + qxy, nxt, nyy + qyy, nyt, ptt + qtt])
        self._t[idx] = t

    def _slot(self) -> int:
        """A history slot to write, emptied: the oldest one if no robot still needs it, else
        a new one (the ring doubles)."""
        cap = self._ht.shape[0]
        if self._h_count == cap:
            old = self._h_start
            if (self._hv[old] & (self._ht[old] >= self._prune)).any():
                order = (old + np.arange(cap)) % cap  # oldest first
                self._ht = np.concatenate([self._ht[order], np.full_like(self._ht, -math.inf)])
                self._hx = np.concatenate([self._hx[order], np.zeros_like(self._hx)])
                self._hv = np.concatenate([self._hv[order], np.zeros_like(self._hv)])
                self._last = np.where(self._last >= 0, (self._last - old) % cap, -1)
                self._h_start = 0
            else:
                self._h_start = (old + 1) % cap
                self._h_count -= 1
        cap = self._ht.shape[0]
        k = (self._h_start + self._h_count) % cap
        self._h_count += 1
        self._ht[k] = -math.inf
        self._hv[k] = False
        return k

    def _remember(self, idx: NDArray[np.intp]) -> None:
        """One history record of the robots ``idx`` at their filter times."""
        if not idx.size:
            return
        t = self._t[idx]
        last = self._last[idx]
        has = last >= 0
        # same time as the robot's latest record: keep the new (corrected) state only
        li, ii = last[has], idx[has]
        same = self._ht[li, ii] >= t[has]
        self._hv[li[same], ii[same]] = False
        k = self._slot()
        self._ht[k, idx] = t
        self._hx[k, idx] = self._x[idx]
        self._hv[k, idx] = True
        self._last[idx] = k
        self._prune[idx] = t - self.history_s

    def _past(self, idx: NDArray[np.intp], t: NDArray[np.float64]
              ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """The state estimates of the robots ``idx`` at earlier times ``t`` (interpolated in
        their history), and which of them have one (False: ``t`` is older than the history)."""
        m = idx.size
        t = np.broadcast_to(t, (m,))
        cap = self._ht.shape[0]
        order = (self._h_start + np.arange(self._h_count)) % cap  # oldest first
        T = self._ht[np.ix_(order, idx)]
        W = self._hv[np.ix_(order, idx)] & (T >= self._prune[idx])
        cols = np.arange(m)
        rows = np.arange(len(order))[:, None]
        upto = np.maximum.accumulate(np.where(W, rows, -1), axis=0)  # latest record <= row
        first = np.argmax(W, axis=0)
        last = upto[-1] if len(order) else np.full(m, -1)
        ok = (last >= 0) & ~(t < T[first, cols])
        out = np.zeros((m, 3))
        if not ok.any():
            return out, ok
        at_end = ok & (t >= T[last, cols])
        out[at_end] = self._hx[order[last[at_end]], idx[at_end]]
        mid = ok & ~at_end
        if mid.any():
            k = np.argmax(W & (T >= t), axis=0)  # the first record at or after t
            on_first = mid & (k == first)
            out[on_first] = self._hx[order[k[on_first]], idx[on_first]]
            between = mid & ~on_first
            if between.any():
                kb, ib = k[between], idx[between]
                kp = upto[kb - 1, cols[between]]
                rec, prev = self._hx[order[kb], ib], self._hx[order[kp], ib]
                t_rec, t_prev = T[kb, cols[between]], T[kp, cols[between]]
                a = (t[between] - t_prev) / (t_rec - t_prev)
                dth = wrap_angle(rec[:, 2] - prev[:, 2])
                out[between] = _columns([
                    prev[:, 0] + a * (rec[:, 0] - prev[:, 0]),
                    prev[:, 1] + a * (rec[:, 1] - prev[:, 1]),
                    wrap_angle(prev[:, 2] + a * dth),
                ])
        return out, ok

    def _gated(self, run: NDArray[np.float64], idx: NDArray[np.intp], tm: NDArray,
               rejected: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Note the gate's verdicts on measurements of the robots ``idx`` stamped ``tm`` in the
        runs ``run`` (first stamp of each robot's current run of rejections); returns which
        rejected ones end a run that has lasted ``reacquire_after`` (to re-acquire on)."""
        j = idx[rejected]
        run[j] = np.minimum(run[j], tm[rejected])
        again = np.zeros_like(rejected)
        again[rejected] = tm[rejected] - run[j] >= self.reacquire_after
        run[idx[~rejected | again]] = math.inf
        return again

    def _correct_pos(self, idx: NDArray[np.intp], zx: NDArray, zy: NDArray,
                     ref: NDArray, tm: NDArray) -> NDArray[np.bool_]:
        """Fuse position fixes ``(zx, zy)`` of the robots ``idx``, innovations formed against
        the poses ``ref`` (the present ones, or the past ones of late fixes), stamped ``tm``.
        Returns which were fused (passed the gate, or re-acquired the robot)."""
        r = self.gps_var
        P = self._P[idx]
        pxx, pxy, pxt, pyy, pyt, ptt = P.T
        ex, ey = zx - ref[:, 0], zy - ref[:, 1]
        sxx, sxy, syy = pxx + r, pxy, pyy + r
        det = sxx * syy - sxy * sxy
        ixx, ixy, iyy = syy / det, -sxy / det, sxx / det
        fused = np.ones(idx.size, dtype=bool)
        if self.gate2 is not None:
            d2 = ex * (ixx * ex + ixy * ey) + ey * (ixy * ex + iyy * ey)
            rejected = d2 > self.gate2
            again = self._gated(self._rej_pos, idx, tm, rejected)
            if again.any():  # lost: the position is the fix (the innovation taken whole)
                j = idx[again]
                self._x[j, 0] += ex[again]
                self._x[j, 1] += ey[again]
                self._P[j, :5] = [r, 0.0, 0.0, r, 0.0]
                self._t_fix[j] = np.maximum(self._t_fix[j], self._t[j])
            fused = ~rejected | again
            keep = ~rejected
            if not keep.all():
                idx, ex, ey, ixx, ixy, iyy = (a[keep] for a in (idx, ex, ey, ixx, ixy, iyy))
                pxx, pxy, pxt, pyy, pyt, ptt = P[keep].T
        # the gap is counted from when a fix was fused, not from its stamp: a steady stream of
        # late fixes (GPS latency) is no gap
        self._t_fix[idx] = np.maximum(self._t_fix[idx], self._t[idx])
        # K = P H^T S^-1, H = [I2 0]; rows of P H^T: (pxx, pxy), (pxy, pyy), (pxt, pyt)
        k00, k01 = pxx * ixx + pxy * ixy, pxx * ixy + pxy * iyy
        k10, k11 = pxy * ixx + pyy * ixy, pxy * ixy + pyy * iyy
        k20, k21 = pxt * ixx + pyt * ixy, pxt * ixy + pyt * iyy
        X = self._x[idx]
        self._x[idx] = _columns([X[:, 0] + k00 * ex + k01 * ey,
                                        X[:, 1] + k10 * ex + k11 * ey,
                                        wrap_angle(X[:, 2] + k20 * ex + k21 * ey)])
        # P <- (I - K H) P
        self._P[idx] = _columns([
            pxx - (k00 * pxx + k01 * pxy),
            pxy - (k00 * pxy + k01 * pyy),
            pxt - (k00 * pxt + k01 * pyt),
            pyy - (k10 * pxy + k11 * pyy),
            pyt - (k10 * pxt + k11 * pyt),
            ptt - (k20 * pxt + k21 * pyt),
        ])
        return fused

    def _correct_yaw(self, idx: NDArray[np.intp], z: NDArray, ref_yaw: NDArray,
                     r: float, tm: NDArray) -> NDArray[np.bool_]:
        """Fuse headings ``z`` of the robots ``idx`` (innovations against ``ref_yaw``) stamped
        ``tm``; returns which were fused (passed the gate, or re-acquired the heading)."""
        P = self._P[idx]
        pxx, pxy, pxt, pyy, pyt, ptt = P.T
        e = wrap_angle(z - ref_yaw)
        s = ptt + r
        fused = np.ones(idx.size, dtype=bool)
        if self.gate2 is not None:
            rejected = e * e / s > self.gate2
            again = self._gated(self._rej_yaw, idx, tm, rejected)
            if again.any():  # lost: the heading is the reading
                j = idx[again]
                self._x[j, 2] = wrap_angle(self._x[j, 2] + e[again])
                self._P[j, 2] = 0.0
                self._P[j, 4] = 0.0
                self._P[j, 5] = r
            fused = ~rejected | again
            keep = ~rejected
            if not keep.all():
                idx, e, s = idx[keep], e[keep], s[keep]
                pxx, pxy, pxt, pyy, pyt, ptt = P[keep].T
        kx, ky, kt = pxt / s, pyt / s, ptt / s
        X = self._x[idx]
        self._x[idx] = _columns([X[:, 0] + kx * e, X[:, 1] + ky * e,
                                        wrap_angle(X[:, 2] + kt * e)])
        self._P[idx] = _columns([pxx - kx * pxt, pxy - kx * pyt, pxt - kx * ptt,
                                        pyy - ky * pyt, pyt - ky * ptt, ptt - kt * ptt])
        return fused

    # ------------------------------------------------------------------ interface
    def command(self, t: float, body_velocity: ArrayLike) -> None:
        """Tell the filter the commanded body velocities ``(n, 3)`` (vx, vy, omega) or
        ``(n, 2)`` (v, omega), used for prediction when a robot has no recent odometry."""
        V = body_velocities(body_velocity, self.n)
        if self._kernels is not None:
            if not V.flags.c_contiguous:
                V = np.ascontiguousarray(V)
            self._kernels["_fused_command_kernel"](self._S, self._F, float(t), V, self._prm)
            return
        self._predict(self._all, t)  # the old command applies up to t
        self._u_cmd[:] = np.where(np.isfinite(V), V, 0.0)
        self._has_cmd[:] = True

    def update(self, t: float, measurements: Measurements) -> NDArray[np.float64]:
        """Fuse the measurements that arrived by ``t``; return ``R_hat`` at ``t``.

        ``measurements``: per-robot records or batches (or both), any order: each robot's
        are fused in the order of their stamps (arrival order among equal stamps).
        """
        if self._kernels is None:
            return self._update_reference(t, measurements)
        packed = _packed_measurements(measurements)
        out = np.empty(3 * self.n)
        status = -1 if packed is None else self._kernels["_fused_update_kernel"](
            self._S, self._F, self._H, *packed, float(t), self._prm, out)
        if status:
            if status == 1:
                self._grow_history()
            else:
                # raises, saying which (nothing was changed)
                _check_batches(batches_of(measurements, _WIDTH), self.n)
                raise ValueError("measurement batches: not usable (their t, robot or values "
                                 "are not as MeasurementBatch documents them)")
        return out

    def _update_reference(self, t: float, measurements: Measurements) -> NDArray[np.float64]:
        """:meth:`update` in numpy (the reference of the compiled kernel)."""
        for kind, idx, tm, vals in self._groups(t, _batches(measurements, self.n)):
            if kind is OdometryReading:
                sel = tm >= self._u_t[idx]
                j = idx[sel]
                self._predict(j, np.maximum(tm[sel], self._t[j]))
                self._u[j] = vals[sel][:, [0, 2, 1]]  # (v, omega, vy) -> (v, vy, omega)
                self._u_t[j] = tm[sel]
                continue
            new = ~self._has_x[idx]
            if new.any():
                self._init(idx[new], vals[new], kind, tm[new], t)
                idx, tm, vals = idx[~new], tm[~new], vals[~new]
                if not idx.size:
                    continue
            late = tm < self._t[idx] - 1e-9
            ref = np.empty((idx.size, 3))
            if late.any():
                ref[late], ok = self._past(idx[late], tm[late])
                if not ok.all():  # older than the history: useless
                    keep = ~late
                    keep[late] = ok
                    idx, tm, vals, ref, late = (a[keep] for a in (idx, tm, vals, ref, late))
            now = ~late
            if now.any():
                self._predict(idx[now], tm[now])
                ref[now] = self._x[idx[now]]
            if kind is GPSFix:
                self._correct_pos(idx, vals[:, 0], vals[:, 1], ref, tm)
                self._t_pos[idx] = np.maximum(self._t_pos[idx], tm)
            elif kind is CompassReading:
                first = ~self._has_yaw[idx]
                if first.any():
                    jf = idx[first]
                    self._x[jf, 2] = wrap_angle(vals[first, 0])
                    self._P[jf, 5] = self.compass_var
                    self._has_yaw[jf] = True
                rest = ~first
                self._correct_yaw(idx[rest], vals[rest, 0], ref[rest, 2], self.compass_var,
                                  tm[rest])
                self._t_yaw[idx] = np.maximum(self._t_yaw[idx], tm)
            elif kind is PoseReading:
                self._correct_pos(idx, vals[:, 0], vals[:, 1], ref, tm)
                # late: the innovation against the past heading; else against the corrected one
                ref_yaw = np.where(late, ref[:, 2], self._x[idx, 2])
                self._correct_yaw(idx, vals[:, 2], ref_yaw, self.compass_var, tm)
                self._has_yaw[idx] = True
                self._t_pos[idx] = np.maximum(self._t_pos[idx], tm)
                self._t_yaw[idx] = np.maximum(self._t_yaw[idx], tm)
        return self._predict_all(t)

    def _groups(self, t: float, batches: list[MeasurementBatch]
                ) -> list[tuple[type, NDArray[np.intp], NDArray[np.float64], NDArray]]:
        """The batches in stamp order, merged: ``(kind, robots, stamps, values)`` groups to
        fuse one after the other, each robot at most once in a group.

        Each robot's measurements keep the order of their stamps (arrival order among equal
        ones): a batch joins the latest group of its kind only if none of its robots is in
        that group or a later one (batches of disjoint robots commute). So a tick's GPS fixes,
        taken at a few instants by different robots, are fused in one pass. Stamps are capped
        at ``t``.
        """
        last = np.full(self.n, -1, dtype=np.intp)  # latest group of each robot
        groups: list[list] = []
        latest: dict[type, int] = {}
        for b in sorted(batches, key=_stamp):
            if not len(b):
                continue
            g = latest.get(b.kind, -1)
            stamps = np.full(len(b), min(b.t, t))
            if g >= 0 and g > last[b.robot].max():
                groups[g][1].append(b.robot)
                groups[g][2].append(stamps)
                groups[g][3].append(b.values)
            else:
                g = latest[b.kind] = len(groups)
                groups.append([b.kind, [b.robot], [stamps], [b.values]])
            last[b.robot] = g
        return [(kind, *(parts[0] if len(parts) == 1 else np.concatenate(parts)
                         for parts in rest)) for kind, *rest in groups]

    def _init(self, idx: NDArray[np.intp], vals: NDArray, kind: type, tm: NDArray,
              t: float) -> None:
        """First measurements of the robots ``idx`` (not seen by position yet)."""
        if kind is CompassReading:
            # no position yet: remember the heading for when the first fix arrives
            self._pend_yaw[idx] = wrap_angle(vals[:, 0])
            self._pend_t[idx] = tm
            self._has_pend[idx] = True
            return
        gv = self.gps_var
        if kind is GPSFix:
            self._x[idx] = _columns([vals[:, 0], vals[:, 1], np.zeros(idx.size)])
            self._P[idx] = [gv, 0.0, 0.0, gv, 0.0, self.initial_var_yaw]
        else:  # PoseReading
            self._x[idx] = _columns([vals[:, 0], vals[:, 1], wrap_angle(vals[:, 2])])
            self._P[idx] = [gv, 0.0, 0.0, gv, 0.0, self.compass_var]
            self._has_yaw[idx] = True
            self._t_yaw[idx] = tm
        self._t_fix[idx] = t  # fused now (a gap counts from fusion, as in _correct_pos)
        self._has_pos[idx] = True
        self._t_pos[idx] = tm
        self._has_x[idx] = True
        self._t[idx] = tm
        pend = idx[self._has_pend[idx] & ~self._has_yaw[idx]]
        self._x[pend, 2] = self._pend_yaw[pend]
        self._P[pend, 5] = self.compass_var
        self._has_yaw[pend] = True
        self._t_yaw[pend] = self._pend_t[pend]
        self._has_pend[idx] = False
        self._remember(idx)

    def _predict_all(self, t: float) -> NDArray[np.float64]:
        seen = self._all if self._seen_all or self._has_x.all() else np.flatnonzero(self._has_x)
        self._predict(seen, t)
        self._remember(seen)  # one history record per robot and tick, for late fixes
        out = np.full((self.n, 3), np.nan)
        out[seen, :2] = self._x[seen, :2]
        yaw = seen[self._has_yaw[seen]]
        out[yaw, 2] = self._x[yaw, 2]
        return out.reshape(-1)

    @property
    def ready(self) -> bool:
        """Every robot has a position and a heading."""
        if not self._seen_all:  # (once seen, robots are never forgotten until reset)
            self._seen_all = bool(self._has_x.all() and self._has_yaw.all())
        return self._seen_all

    def age(self, t: float) -> NDArray[np.float64]:
        """Seconds since each robot's last absolute measurement (older of position, heading)."""
        return t - np.minimum(self._t_pos, self._t_yaw)

    def max_age(self, t: float) -> float:
        """``age(t).max()``."""
        return t - min(float(self._t_pos.min()), float(self._t_yaw.min()))

    def position_sigma(self) -> NDArray[np.float64]:
        """Each robot's one-sigma position uncertainty, m: the square root of the largest
        eigenvalue of its 2x2 position covariance, shape (n,) (NaN if unseen)."""
        return np.where(self._has_x, _position_sigma(self._P), np.nan)

    def fault(self, t: float) -> str | None:
        """None while the estimate is fit to control with at ``t``, else why not.

        In order: a robot not seen yet (no position, or no heading); a heading older than
        ``heading_timeout``; a position fix older than ``position_timeout``; headings (fixes)
        all rejected by the gate for longer than ``heading_timeout`` (``position_timeout``),
        until ``reacquire_after`` re-acquires them; the robot with the largest position
        uncertainty if it is over ``max_position_sigma``. Judged on the state of the last
        :meth:`update` (call it with that update's ``t``).
        """
        if self._kernels is not None and self._kernels["_fused_health"](
                self._S, self._F, float(t), self.heading_timeout, self.position_timeout,
                self.max_position_sigma * self.max_position_sigma):
            self._seen_all = True
            return None  # the common case, once per servo tick
        t_pos, t_yaw = self._t_pos, self._t_yaw
        if not self.ready:
            return _never_seen(t_pos, t_yaw) or "not every robot seen yet"
        if t - float(t_yaw.min()) > self.heading_timeout:
            return _too_old(t, t_yaw, self.heading_timeout, "heading")
        if t - float(t_pos.min()) > self.position_timeout:
            return _too_old(t, t_pos, self.position_timeout, "position fix")
        for run, timeout, what in ((self._rej_yaw, self.heading_timeout, "headings"),
                                   (self._rej_pos, self.position_timeout, "position fixes")):
            since = t - run  # (inf where no run is on: t - inf is -inf)
            worst = int(np.argmax(since))
            if since[worst] > timeout:
                return (f"robot {worst + 1}: every one of its {what} rejected as an outlier "
                        f"for {_g(float(since[worst]))} s (re-acquired after "
                        f"{_g(self.reacquire_after)} s)")
        P = self._P
        bound2 = self.max_position_sigma * self.max_position_sigma
        # the trace bounds the largest eigenvalue (NaN: out)
        if (P[:, 0] + P[:, 3] <= bound2).all():
            return None
        sigma = _position_sigma(P)
        bad = ~np.isfinite(sigma)
        if bad.any():
            return f"robot {int(np.argmax(bad)) + 1}: position covariance not finite"
        worst = int(np.argmax(sigma))
        if sigma[worst] <= self.max_position_sigma:
            return None
        gap = t - float(self._t_fix[worst])
        return (f"robot {worst + 1}: position uncertainty {sigma[worst]:.2f} m over the "
                f"{_g(self.max_position_sigma)} m bound (no position fix fused for {_g(gap)} s)")

    def covariance(self) -> NDArray[np.float64]:
        """Per-robot 3x3 covariances of ``(x, y, yaw)``, shape (n, 3, 3) (NaN if unseen)."""
        a, b, c, d, e, g = self._P.T
        out = np.stack([a, b, c, b, d, e, c, e, g], axis=1).reshape(self.n, 3, 3)
        out[~self._has_x] = np.nan
        return out


# ----------------------------------------------------------------------------- compiled path
# The estimators' per-tick arithmetic as plain loops over measurement rows and robots, in the
# subset of Python that numba compiles (floats, math, preallocated arrays). Compiled, they are
# the fast backend; the numpy methods above are the reference they are tested against
# (tests/test_compiled_models.py). Each robot's measurements are fused in the order of their
# stamps, as the reference's groups fuse them (robots never interact in the filter).
#
# Packed state, one row per robot (columns of FusedEstimator._S and _F):
_X, _PC, _T, _TFIX, _U, _UT, _UCMD, _TPOS, _TYAW, _PEND_YAW, _PEND_T, _PRUNE = (
    0, 3, 9, 10, 11, 14, 15, 18, 19, 20, 21, 22)
_HEAD, _COUNT = 23, 24  # the robot's history ring: its oldest slot, its number of records
_REJ_POS, _REJ_YAW = 25, 26  # first stamp of the current run of gated fixes, headings (or inf)
# the last prediction's mid-step heading (NaN: none) and its cosine and sine, kept for the next
_THM, _COS, _SIN = 27, 28, 29
_NS = 30
_HAS_X, _HAS_YAW, _HAS_POS, _HAS_CMD, _HAS_PEND = 0, 1, 2, 3, 4
_NF = 5
# measurement kinds as codes; value widths (those of the batches' packed form)
_GPS, _COMPASS, _POSE, _ODOMETRY = (int(_PACKED_KINDS[k][0]) for k in (
    GPSFix, CompassReading, PoseReading, OdometryReading))
_KIND_CODE = {kind: int(code) for kind, (code, _) in _PACKED_KINDS.items()}
_WIDTH = {kind: width for kind, (_, width) in _PACKED_KINDS.items()}
# parameters (FusedEstimator._prm)
(_GPS_VAR, _COMPASS_VAR, _SV2, _SW2, _Q_XY, _Q_YAW, _Q_XY_NO, _Q_YAW_NO, _INIT_VAR_YAW,
 _ODO_TIMEOUT, _HISTORY_S, _GATE2, _COAST_VAR_V, _COAST_AFTER, _REACQUIRE) = range(15)


@inline_when_compiled
def _fused_predict(S, F, i, t, prm):
    """FusedEstimator._predict of robot ``i`` to time ``t``."""
    t_old = S[i, _T]
    h = t - t_old
    if not (h > 0 and F[i, _HAS_X]):
        if t > t_old:
            S[i, _T] = t
        return
    odo = t_old - S[i, _UT] <= prm[_ODO_TIMEOUT]
    if odo:
        v, vy, w = S[i, _U], S[i, _U + 1], S[i, _U + 2]
    else:
        v, vy, w = S[i, _UCMD], S[i, _UCMD + 1], S[i, _UCMD + 2]
    known = odo or F[i, _HAS_CMD]
    th = S[i, _X + 2]
    thm = th + 0.5 * w * h
    # a robot that does not turn predicts along one heading until a correction moves it: its
    # cosine and sine are kept (the same values; NaN never equals)
    if thm != S[i, _THM]:
        c, s = math.cos(thm), math.sin(thm)
        S[i, _THM] = thm
        S[i, _COS] = c
        S[i, _SIN] = s
    else:
        c = S[i, _COS]
        s = thm if thm == 0.0 else S[i, _SIN]  # (0.0 == -0.0: sin keeps a zero's sign)
    dx = (v * c - vy * s) * h
    dy = (v * s + vy * c) * h
    a, b = -dy, dx
    pxx, pxy, pxt = S[i, _PC], S[i, _PC + 1], S[i, _PC + 2]
    pyy, pyt, ptt = S[i, _PC + 3], S[i, _PC + 4], S[i, _PC + 5]
    nxt = pxt + a * ptt
    nyt = pyt + b * ptt
    nxx = pxx + 2 * a * pxt + a * a * ptt
    nxy = pxy + a * pyt + b * pxt + a * b * ptt
    nyy = pyy + 2 * b * pyt + b * b * ptt
    h2 = h * h
    sv2 = prm[_SV2]
    qxy_density = prm[_Q_XY] if known else prm[_Q_XY_NO]
    qpar = sv2 * h2 + qxy_density * h
    qperp = (sv2 * h2 if vy != 0.0 else 0.0) + qxy_density * h
    qxx = qpar * c * c + qperp * s * s
    qyy = qpar * s * s + qperp * c * c
    qxy = (qpar - qperp) * c * s
    qtt = prm[_SW2] * h2 + (prm[_Q_YAW] if known else prm[_Q_YAW_NO]) * h
    t_fix = S[i, _TFIX]
    g1 = t - t_fix - prm[_COAST_AFTER]
    if g1 > 0.0:
        g0 = t_old - t_fix - prm[_COAST_AFTER]
        drift = prm[_COAST_VAR_V] * (g1 * g1 - (g0 * g0 if g0 > 0.0 else 0.0))
        qxx = qxx + drift
        qyy = qyy + drift
    S[i, _X] = S[i, _X] + dx
    S[i, _X + 1] = S[i, _X + 1] + dy
    S[i, _X + 2] = wrap_angle_float(th + w * h)
    S[i, _PC] = nxx + qxx
    S[i, _PC + 1] = nxy + qxy
    S[i, _PC + 2] = nxt
    S[i, _PC + 3] = nyy + qyy
    S[i, _PC + 4] = nyt
    S[i, _PC + 5] = ptt + qtt
    S[i, _T] = t


def _fused_gated(S, i, col, tm, prm):
    """FusedEstimator._gated for one rejected measurement of robot ``i`` (run in column
    ``col``): True when the run has lasted ``reacquire_after`` (re-acquire; the run ends)."""
    if tm < S[i, col]:
        S[i, col] = tm
    if tm - S[i, col] >= prm[_REACQUIRE]:
        S[i, col] = math.inf
        return True
    return False


def _fused_correct_pos(S, i, zx, zy, rx, ry, tm, prm):
    """FusedEstimator._correct_pos of robot ``i`` (innovation against ``(rx, ry)``); returns
    whether the fix was fused."""
    r = prm[_GPS_VAR]
    pxx, pxy, pxt = S[i, _PC], S[i, _PC + 1], S[i, _PC + 2]
    pyy, pyt, ptt = S[i, _PC + 3], S[i, _PC + 4], S[i, _PC + 5]
    ex, ey = zx - rx, zy - ry
    sxx, sxy, syy = pxx + r, pxy, pyy + r
    det = sxx * syy - sxy * sxy
    ixx, ixy, iyy = syy / det, -sxy / det, sxx / det
    d2 = ex * (ixx * ex + ixy * ey) + ey * (ixy * ex + iyy * ey)
    if d2 > prm[_GATE2]:
        if not _fused_gated(S, i, _REJ_POS, tm, prm):
            return False
        S[i, _X] = S[i, _X] + ex  # lost: the position is the fix
        S[i, _X + 1] = S[i, _X + 1] + ey
        S[i, _PC] = r
        S[i, _PC + 1] = 0.0
        S[i, _PC + 2] = 0.0
        S[i, _PC + 3] = r
        S[i, _PC + 4] = 0.0
        if S[i, _T] > S[i, _TFIX]:
            S[i, _TFIX] = S[i, _T]
        return True
    S[i, _REJ_POS] = math.inf
    if S[i, _T] > S[i, _TFIX]:
        S[i, _TFIX] = S[i, _T]
    k00, k01 = pxx * ixx + pxy * ixy, pxx * ixy + pxy * iyy
    k10, k11 = pxy * ixx + pyy * ixy, pxy * ixy + pyy * iyy
    k20, k21 = pxt * ixx + pyt * ixy, pxt * ixy + pyt * iyy
    S[i, _X] = S[i, _X] + k00 * ex + k01 * ey
    S[i, _X + 1] = S[i, _X + 1] + k10 * ex + k11 * ey
    S[i, _X + 2] = wrap_angle_float(S[i, _X + 2] + k20 * ex + k21 * ey)
    S[i, _PC] = pxx - (k00 * pxx + k01 * pxy)
    S[i, _PC + 1] = pxy - (k00 * pxy + k01 * pyy)
    S[i, _PC + 2] = pxt - (k00 * pxt + k01 * pyt)
    S[i, _PC + 3] = pyy - (k10 * pxy + k11 * pyy)
    S[i, _PC + 4] = pyt - (k10 * pxt + k11 * pyt)
    S[i, _PC + 5] = ptt - (k20 * pxt + k21 * pyt)
    return True


def _fused_correct_yaw(S, i, z, ref_yaw, r, tm, prm):
    """FusedEstimator._correct_yaw of robot ``i``; returns whether the heading was fused."""
    pxx, pxy, pxt = S[i, _PC], S[i, _PC + 1], S[i, _PC + 2]
    pyy, pyt, ptt = S[i, _PC + 3], S[i, _PC + 4], S[i, _PC + 5]
    e = wrap_angle_float(z - ref_yaw)
    s = ptt + r
    if e * e / s > prm[_GATE2]:
        if not _fused_gated(S, i, _REJ_YAW, tm, prm):
            return False
        S[i, _X + 2] = wrap_angle_float(S[i, _X + 2] + e)  # lost: the heading is the reading
        S[i, _PC + 2] = 0.0
        S[i, _PC + 4] = 0.0
        S[i, _PC + 5] = r
        return True
    S[i, _REJ_YAW] = math.inf
    kx, ky, kt = pxt / s, pyt / s, ptt / s
    S[i, _X] = S[i, _X] + kx * e
    S[i, _X + 1] = S[i, _X + 1] + ky * e
    S[i, _X + 2] = wrap_angle_float(S[i, _X + 2] + kt * e)
    S[i, _PC] = pxx - kx * pxt
    S[i, _PC + 1] = pxy - kx * pyt
    S[i, _PC + 2] = pxt - kx * ptt
    S[i, _PC + 3] = pyy - ky * pyt
    S[i, _PC + 4] = pyt - ky * ptt
    S[i, _PC + 5] = ptt - kt * ptt
    return True


@inline_when_compiled
def _fused_remember(S, H, i, history_s):
    """One history record of robot ``i`` at its filter time, in its ring ``H[:, i]`` (slots of
    ``(t, x, y, yaw)``); records older than the window are dropped."""
    # (slots wrap by a subtraction, not %: 0 <= head < cap and 0 <= cnt <= cap, and an
    # integer remainder per robot and tick was a tenth of the update's time)
    cap = H.shape[0]
    t = S[i, _T]
    head, cnt = int(S[i, _HEAD]), int(S[i, _COUNT])
    last = head + cnt - 1
    if last >= cap:
        last -= cap
    if cnt > 0 and H[last, i, 0] >= t:
        k = last  # same time as the latest record: keep the new (corrected) state only
    else:
        if cnt == cap:  # (never: the update keeps two slots free, see _fused_update_kernel)
            head = head + 1 if head + 1 < cap else 0
            cnt -= 1
        k = head + cnt
        if k >= cap:
            k -= cap
        cnt += 1
    H[k, i, 0] = t
    H[k, i, 1] = S[i, _X]
    H[k, i, 2] = S[i, _X + 1]
    H[k, i, 3] = S[i, _X + 2]
    prune = t - history_s
    S[i, _PRUNE] = prune
    while cnt > 0 and H[head, i, 0] < prune:
        head = head + 1 if head + 1 < cap else 0
        cnt -= 1
    S[i, _HEAD] = head
    S[i, _COUNT] = cnt


def _fused_past(S, H, i, tq):
    """FusedEstimator._past of robot ``i`` at ``tq``: ``(ok, x, y, yaw)``."""
    cap = H.shape[0]
    head, cnt = int(S[i, _HEAD]), int(S[i, _COUNT])
    if cnt == 0 or tq < H[head, i, 0]:
        return False, 0.0, 0.0, 0.0
    last = (head + cnt - 1) % cap
    if tq >= H[last, i, 0]:
        return True, H[last, i, 1], H[last, i, 2], H[last, i, 3]
    # the first record at or after tq (a binary search: the record times increase, the first
    # is at or before tq and the last after it)
    lo, j = 0, cnt - 1
    while lo < j:
        mid = (lo + j) // 2
        if H[(head + mid) % cap, i, 0] < tq:
            lo = mid + 1
        else:
            j = mid
    k = (head + j) % cap
    if j == 0:
        return True, H[k, i, 1], H[k, i, 2], H[k, i, 3]
    p = (head + j - 1) % cap
    a = (tq - H[p, i, 0]) / (H[k, i, 0] - H[p, i, 0])
    dth = wrap_angle_float(H[k, i, 3] - H[p, i, 3])
    return (True, H[p, i, 1] + a * (H[k, i, 1] - H[p, i, 1]),
            H[p, i, 2] + a * (H[k, i, 2] - H[p, i, 2]),
            wrap_angle_float(H[p, i, 3] + a * dth))


def _fused_init(S, F, H, kind, i, tm, v0, v1, v2, t, prm):
    """FusedEstimator._init of robot ``i`` (not seen by position yet)."""
    if kind == _COMPASS:
        S[i, _PEND_YAW] = wrap_angle_float(v0)
        S[i, _PEND_T] = tm
        F[i, _HAS_PEND] = True
        return
    gv = prm[_GPS_VAR]
    S[i, _X] = v0
    S[i, _X + 1] = v1
    S[i, _PC] = gv
    S[i, _PC + 1] = 0.0
    S[i, _PC + 2] = 0.0
    S[i, _PC + 3] = gv
    S[i, _PC + 4] = 0.0
    if kind == _GPS:
        S[i, _X + 2] = 0.0
        S[i, _PC + 5] = prm[_INIT_VAR_YAW]
    else:  # pose
        S[i, _X + 2] = wrap_angle_float(v2)
        S[i, _PC + 5] = prm[_COMPASS_VAR]
        F[i, _HAS_YAW] = True
        S[i, _TYAW] = tm
    S[i, _TFIX] = t
    F[i, _HAS_POS] = True
    S[i, _TPOS] = tm
    F[i, _HAS_X] = True
    S[i, _T] = tm
    if F[i, _HAS_PEND] and not F[i, _HAS_YAW]:
        S[i, _X + 2] = S[i, _PEND_YAW]
        S[i, _PC + 5] = prm[_COMPASS_VAR]
        F[i, _HAS_YAW] = True
        S[i, _TYAW] = S[i, _PEND_T]
    F[i, _HAS_PEND] = False
    _fused_remember(S, H, i, prm[_HISTORY_S])


def _fused_measurement(S, F, H, kind, i, tm, v0, v1, v2, t, prm):
    """Fuse one measurement of robot ``i`` stamped ``tm`` (values ``v0, v1, v2``)."""
    if kind == _ODOMETRY:
        if tm >= S[i, _UT]:
            ti = S[i, _T]
            _fused_predict(S, F, i, tm if tm >= ti else ti, prm)
            S[i, _U] = v0  # (v, omega, vy) -> (v, vy, omega)
            S[i, _U + 1] = v2
            S[i, _U + 2] = v1
            S[i, _UT] = tm
        return
    if not F[i, _HAS_X]:
        _fused_init(S, F, H, kind, i, tm, v0, v1, v2, t, prm)
        return
    late = tm < S[i, _T] - 1e-9
    if late:
        ok, r0, r1, r2 = _fused_past(S, H, i, tm)
        if not ok:  # older than the history: useless
            return
    else:
        _fused_predict(S, F, i, tm, prm)
        r0, r1, r2 = S[i, _X], S[i, _X + 1], S[i, _X + 2]
    if kind == _GPS:
        _fused_correct_pos(S, i, v0, v1, r0, r1, tm, prm)
        if tm > S[i, _TPOS]:
            S[i, _TPOS] = tm
    elif kind == _COMPASS:
        if not F[i, _HAS_YAW]:
            S[i, _X + 2] = wrap_angle_float(v0)
            S[i, _PC + 5] = prm[_COMPASS_VAR]
            F[i, _HAS_YAW] = True
        else:
            _fused_correct_yaw(S, i, v0, r2, prm[_COMPASS_VAR], tm, prm)
        if tm > S[i, _TYAW]:
            S[i, _TYAW] = tm
    else:  # pose
        _fused_correct_pos(S, i, v0, v1, r0, r1, tm, prm)
        # late: the innovation against the past heading; else against the corrected one
        _fused_correct_yaw(S, i, v2, r2 if late else S[i, _X + 2], prm[_COMPASS_VAR], tm, prm)
        F[i, _HAS_YAW] = True
        if tm > S[i, _TPOS]:
            S[i, _TPOS] = tm
        if tm > S[i, _TYAW]:
            S[i, _TYAW] = tm


def _fused_update_kernel(S, F, H, head, body, t, prm, out):
    """FusedEstimator.update: fuse the packed batches (:func:`_packed`), predict every seen
    robot to ``t``, write ``R_hat`` to ``out`` (3 n,).

    Returns 0, or 1 when a robot's history ring is short of room for the next update (the
    caller grows it), or ``2 + r`` when the ``r``-th robot index names no robot (nothing is
    changed then).
    """
    n = S.shape[0]
    nb = head.shape[0]
    status = _check_packed(head, body, n)
    if status:
        return status
    order = np.argsort(head[:, 1], kind="mergesort")  # stable: arrival order among equals
    starts = np.empty(nb, dtype=np.int64)
    o = 0
    for b in range(nb):
        starts[b] = o
        o += int(head[b, 2]) * (1 + _width(int(head[b, 0])))
    for q in range(nb):
        b = order[q]
        kind, m = int(head[b, 0]), int(head[b, 2])
        tm = t if t < head[b, 1] else head[b, 1]  # stamps capped at t
        width = _width(kind)
        o = starts[b]
        v = o + m  # the values follow the robots
        for r in range(o, o + m):
            v0 = body[v]
            v1 = body[v + 1] if width > 1 else 0.0
            v2 = body[v + 2] if width > 2 else 0.0
            v += width
            _fused_measurement(S, F, H, kind, int(body[r]), tm, v0, v1, v2, t, prm)
    cap = H.shape[0]
    for i in range(n):
        if F[i, _HAS_X]:
            _fused_predict(S, F, i, t, prm)
            _fused_remember(S, H, i, prm[_HISTORY_S])
            out[3 * i] = S[i, _X]
            out[3 * i + 1] = S[i, _X + 1]
            out[3 * i + 2] = S[i, _X + 2] if F[i, _HAS_YAW] else math.nan
            if S[i, _COUNT] > cap - 2:  # the next update may add two records (init, tick)
                status = 1
        else:
            out[3 * i] = math.nan
            out[3 * i + 1] = math.nan
            out[3 * i + 2] = math.nan
    return status


def _width(kind):
    """Values per row of a measurement kind."""
    return 2 if kind == _GPS else (1 if kind == _COMPASS else 3)


def _check_packed(head, body, n):
    """0 if every robot index of the packed batches is in ``[0, n)``, else ``2 + r`` for the
    ``r``-th index (counted over the batches)."""
    o = 0
    r = 0
    for b in range(head.shape[0]):
        m = int(head[b, 2])
        for j in range(o, o + m):
            if not (0 <= body[j] < n):
                return 2 + r
            r += 1
        o += m * (1 + _width(int(head[b, 0])))
    return 0


def _fused_command_kernel(S, F, t, V, prm):
    """FusedEstimator.command: predict every robot to ``t``, then hold the commands ``V``
    (n, 3), non-finite entries as zero."""
    for i in range(S.shape[0]):
        if t > S[i, _T]:  # (the servo loop's update has predicted every robot to t already)
            _fused_predict(S, F, i, t, prm)
        for j in range(3):
            S[i, _UCMD + j] = V[i, j] if math.isfinite(V[i, j]) else 0.0
        F[i, _HAS_CMD] = True


def _fused_health(S, F, t, heading_timeout, position_timeout, bound2):
    """FusedEstimator.fault's common case: True when every robot is seen, within both
    timeouts and its position covariance's trace within ``bound2`` (then there is no fault);
    False when the full check must say why."""
    for i in range(S.shape[0]):
        if not (F[i, _HAS_X] and F[i, _HAS_YAW]):
            return False
        if t - S[i, _TYAW] > heading_timeout or t - S[i, _TPOS] > position_timeout:
            return False
        if t - S[i, _REJ_YAW] > heading_timeout or t - S[i, _REJ_POS] > position_timeout:
            return False  # a run of gated measurements (none: t - inf, never over)
        if not (S[i, _PC] + S[i, _PC + 3] <= bound2):
            return False
    return True


def _raw_update_kernel(R, tp, head, body):
    """RawEstimator.update on packed batches (:func:`_packed`), in arrival order: ``R``
    (n, 3) poses, ``tp`` (n, 2) stamps of position and heading. Returns 0, or ``2 + r`` when
    the ``r``-th robot index names no robot (nothing is changed then)."""
    status = _check_packed(head, body, R.shape[0])
    if status:
        return status
    o = 0
    for b in range(head.shape[0]):
        kind, tm, m = int(head[b, 0]), head[b, 1], int(head[b, 2])
        v = o + m
        for r in range(o, o + m):
            i = int(body[r])
            if kind == _GPS:
                if tm >= tp[i, 0] and math.isfinite(body[v]) and math.isfinite(body[v + 1]):
                    R[i, 0] = body[v]
                    R[i, 1] = body[v + 1]
                    tp[i, 0] = tm
            elif kind == _COMPASS:
                if tm >= tp[i, 1] and math.isfinite(body[v]):
                    R[i, 2] = wrap_angle_float(body[v])
                    tp[i, 1] = tm
            elif kind == _POSE:
                if (tm >= max(tp[i, 0], tp[i, 1])
                        and math.isfinite(body[v] + body[v + 1] + body[v + 2])):
                    R[i, 0] = body[v]
                    R[i, 1] = body[v + 1]
                    R[i, 2] = wrap_angle_float(body[v + 2])
                    tp[i, 0] = tm
                    tp[i, 1] = tm
            v += _width(kind)
        o = v
    return 0


def _raw_health(tp, t, position_timeout, heading_timeout):
    """RawEstimator.fault's common case: True when every robot's fix and heading are within
    their timeouts (then there is no fault); False when the full check must say why."""
    for i in range(tp.shape[0]):
        if not (t - tp[i, 0] <= position_timeout and t - tp[i, 1] <= heading_timeout):
            return False
    return True


_FUSED_KERNELS = (wrap_angle_float, _width, _check_packed, _fused_predict, _fused_gated,
                  _fused_correct_pos,
                  _fused_correct_yaw, _fused_remember, _fused_past, _fused_init,
                  _fused_measurement, _fused_update_kernel, _fused_command_kernel, _fused_health)
def _unpacked(stream):
    """A tick's packed batches (:func:`_stream`: the batches' :attr:`MeasurementBatch.packed`
    rows one after the other) as the kernels' ``head`` and ``body`` (:func:`_packed`)."""
    n_head = 0
    n_body = 0
    o = 0
    while o < stream.shape[0]:
        size = int(stream[o + 2]) * (1 + _width(int(stream[o])))
        n_head += 1
        n_body += size
        o += 3 + size
    head = np.empty((n_head, 3))
    body = np.empty(n_body)
    o = 0
    k = 0
    for b in range(n_head):
        size = int(stream[o + 2]) * (1 + _width(int(stream[o])))
        for j in range(3):
            head[b, j] = stream[o + j]
        for j in range(size):
            body[k + j] = stream[o + 3 + j]
        k += size
        o += 3 + size
    return head, body


def _raw_update_stream(R, tp, stream):
    """:func:`_raw_update_kernel` on a tick's packed batches as one row (:func:`_stream`)."""
    head, body = _unpacked(stream)
    return _raw_update_kernel(R, tp, head, body)


_RAW_KERNELS = (wrap_angle_float, _width, _check_packed, _raw_update_kernel, _raw_health,
                _unpacked, _raw_update_stream)


def _packed(batches: list[MeasurementBatch]) -> tuple[NDArray, NDArray] | None:
    """Batches as the kernels' two arrays (two numpy calls, whatever their number): ``head``
    (one row ``(kind code, t, m)`` per batch) and ``body`` (each batch's ``m`` robot indices,
    then its values row by row). None if a batch's robots are not integers or its values not
    one row of the kind's fields per robot (:func:`_check_batches` then says which)."""
    head: list[tuple[int, float, int]] = []
    body: list[NDArray] = []
    for b in batches:
        r, x = b.robot, b.values
        m = len(r)
        if not m:
            continue
        if r.dtype.kind not in "iu" or r.ndim != 1 or x.shape != (m, _WIDTH[b.kind]):
            return None  # (kernels read exactly these shapes: bounds are not checked there)
        head.append((_KIND_CODE[b.kind], b.t, m))
        body.append(r)
        body.append(x.reshape(-1))
    if not head:
        return _NO_BATCHES
    # (robot indices as floats: exact below 2**53; out-of-range ones are caught in the kernel)
    return np.array(head, dtype=float), np.concatenate(body, dtype=float, casting="unsafe")


_NO_BATCHES = (np.zeros((0, 3)), np.zeros(0))
# each fused kind's code in the packed head and its values per row
_CODE_WIDTH = {kind: (float(code), _WIDTH[kind]) for kind, code in _KIND_CODE.items()
               if kind in _WIDTH}


_NO_STREAM = np.zeros(0)
_NO_STREAM.setflags(write=False)  # (read-only as every stream: one compiled type for all)


def _stream(measurements: Measurements) -> NDArray[np.float64] | None:
    """The batches' packed forms (:attr:`~clusterspace.models.sensors.MeasurementBatch.packed`,
    made where each batch was made) one after the other, read-only: what
    :func:`_raw_update_stream` reads. A list of batches (what the simulated plant delivers each
    tick) costs one join of their bytes (half of what ``numpy.concatenate`` costs on a few
    small arrays; every packed form is a contiguous float64 array, see
    :func:`~clusterspace.models.sensors._packed_batch`); per-robot records are batched first
    (:func:`~clusterspace.models.sensors.batches_of`). None if a batch has no packed form
    (:func:`_check_batches` then says why)."""
    if type(measurements) is list:
        try:
            pieces = [b.packed for b in measurements]
        except AttributeError:  # records among the batches
            pieces = [b.packed for b in batches_of(measurements, _WIDTH)]
    else:
        pieces = [b.packed for b in batches_of(measurements, _WIDTH)]
    if not pieces:
        return _NO_STREAM
    try:
        return np.frombuffer(b"".join(pieces))
    except TypeError:  # (a None among them)
        return None


def _packed_measurements(measurements: Measurements) -> tuple[NDArray, NDArray] | None:
    """:func:`_packed` of ``batches_of(measurements, _WIDTH)``: what ``update`` hands its
    kernel. A list of batches only (what the simulated plant delivers each tick) is packed
    as it is, without the regrouping pass; anything else goes through
    :func:`~clusterspace.models.sensors.batches_of` first."""
    if type(measurements) is list:
        packed = _packed_batch_list(measurements)
        if packed is not False:
            return packed
    return _packed(batches_of(measurements, _WIDTH))


def _packed_batch_list(measurements: list) -> tuple[NDArray, NDArray] | bool | None:
    """:func:`_packed` of a list of batches in one pass (the servo loop's case, every tick),
    or False when the list holds anything but batches. Batches of other kinds (a field
    sample's) are left to other readers."""
    head: list[tuple[float, float, int]] = []
    body: list[NDArray] = []
    kinds = _CODE_WIDTH
    for b in measurements:
        if type(b) is not MeasurementBatch:
            return False
        kind = kinds.get(b.kind)
        if kind is None:
            continue
        r, x = b.robot, b.values
        m = r.size
        if not m:
            continue
        if r.dtype.kind not in "iu" or r.ndim != 1 or x.shape != (m, kind[1]):
            return None
        head.append((kind[0], b.t, m))
        body.append(r)
        body.append(x.reshape(-1))
    if not head:
        return _NO_BATCHES
    return np.array(head), np.concatenate(body, dtype=float, casting="unsafe")
