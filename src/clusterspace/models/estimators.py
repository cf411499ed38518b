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
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.models.sensors import (
    CompassReading,
    GPSFix,
    Measurement,
    OdometryReading,
    PoseReading,
    cep_to_sigma,
)

__all__ = ["FusedEstimator", "RawEstimator"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return _PI - ((_PI - a) % _TWO_PI)


def _stamp(m: Measurement) -> float:
    return m.t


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


def _never_seen(t_pos: list[float], t_yaw: list[float]) -> str | None:
    """Why an estimator is not ready: the first robot without a position or a heading."""
    for i, (tp, ty) in enumerate(zip(t_pos, t_yaw, strict=True)):
        if tp == -math.inf:
            return f"robot {i + 1}: no position fix yet"
        if ty == -math.inf:
            return f"robot {i + 1}: no heading yet"
    return None


def _too_old(t: float, stamps: list[float], timeout: float, what: str) -> str | None:
    """The robot whose ``what`` is the oldest beyond ``timeout``, as a fault message."""
    oldest = min(stamps)
    if t - oldest <= timeout:
        return None
    i = stamps.index(oldest)
    return (f"robot {i + 1}: no {what} for {_g(t - oldest)} s, over the "
            f"{_g(timeout)} s {what.split()[0]} timeout")


def _robot(m: Measurement, n: int) -> int:
    i = m.robot
    if not (isinstance(i, int | np.integer) and 0 <= i < n):
        raise ValueError(f"measurement robot: expected an index in [0, {n}), got {i!r}")
    return int(i)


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
    ) -> None:
        self.n = _check_n(n)
        self.position_timeout = _check_timeout("position_timeout", position_timeout)
        self.heading_timeout = _check_timeout("heading_timeout", heading_timeout)
        self.reset()

    def reset(self) -> None:
        """Forget every measurement."""
        self._R = np.full(3 * self.n, np.nan)
        self._t_pos = [-math.inf] * self.n
        self._t_yaw = [-math.inf] * self.n

    def update(self, t: float, measurements: Iterable[Measurement]) -> NDArray[np.float64]:
        """Take the latest (by measurement time) of each kind per robot; return ``R_hat``."""
        R = self._R
        n = self.n
        t_pos, t_yaw = self._t_pos, self._t_yaw
        isfinite = math.isfinite
        for m in measurements:
            i = m.robot
            if type(i) is not int or not 0 <= i < n:  # the common case skips the call
                i = _robot(m, n)
            if isinstance(m, GPSFix):
                if m.t >= t_pos[i] and isfinite(m.x) and isfinite(m.y):
                    R[3 * i], R[3 * i + 1] = m.x, m.y
                    t_pos[i] = m.t
            elif isinstance(m, CompassReading):
                if m.t >= t_yaw[i] and isfinite(m.yaw):
                    R[3 * i + 2] = _wrap(m.yaw)
                    t_yaw[i] = m.t
            elif isinstance(m, PoseReading):
                if m.t >= max(t_pos[i], t_yaw[i]) and isfinite(m.x + m.y + m.yaw):
                    R[3 * i], R[3 * i + 1], R[3 * i + 2] = m.x, m.y, _wrap(m.yaw)
                    t_pos[i] = t_yaw[i] = m.t
            # odometry carries no absolute information: the paper's estimator ignores it
        return R.copy()

    @property
    def ready(self) -> bool:
        """Every robot has a position and a heading."""
        # R entries are set only together with their (finite) stamps: no numpy call needed
        return -math.inf not in self._t_pos and -math.inf not in self._t_yaw

    def age(self, t: float) -> NDArray[np.float64]:
        """Seconds since each robot's pose was last refreshed (older of position, heading)."""
        return t - np.minimum(np.array(self._t_pos), np.array(self._t_yaw))

    def max_age(self, t: float) -> float:
        """``age(t).max()`` on plain floats (the servo loop asks every tick)."""
        return t - min(min(self._t_pos), min(self._t_yaw))

    def fault(self, t: float) -> str | None:
        """None if every robot's fix and heading are fresh at ``t``, else why not (the robot
        with the oldest stale input, or the first one not seen yet)."""
        t_pos, t_yaw = self._t_pos, self._t_yaw
        if -math.inf in t_pos or -math.inf in t_yaw:
            return _never_seen(t_pos, t_yaw)
        if t - min(t_pos) <= self.position_timeout and t - min(t_yaw) <= self.heading_timeout:
            return None  # the common case, once per servo tick
        return (_too_old(t, t_pos, self.position_timeout, "position fix")
                or _too_old(t, t_yaw, self.heading_timeout, "heading"))

    def estimate(self) -> NDArray[np.float64]:
        """The current ``R_hat`` (no update)."""
        return self._R.copy()


def _position_sigma(P: list[float]) -> float:
    """sqrt of the largest eigenvalue of the 2x2 position block of a packed covariance."""
    a, b, d = P[0], P[1], P[3]
    return math.sqrt(0.5 * (a + d) + math.sqrt(0.25 * (a - d) ** 2 + b * b))


class _RobotEKF:
    """EKF of one robot on (x, y, yaw) with body-velocity input; plain floats for speed."""

    __slots__ = (
        "P",
        "has_cmd",
        "hist",
        "t",
        "t_fix",
        "u",
        "u_cmd",
        "u_t",
        "x",
    )

    def __init__(self) -> None:
        self.x: list[float] | None = None  # [x, y, yaw]
        self.P: list[float] = [0.0] * 6  # symmetric: xx, xy, xth, yy, yth, thth
        self.t = -math.inf
        self.t_fix = -math.inf  # filter time at which the last position fix was fused
        self.u = (0.0, 0.0, 0.0)  # last odometry (v, vy, omega)
        self.u_t = -math.inf
        self.u_cmd = (0.0, 0.0, 0.0)
        self.has_cmd = False
        self.hist: deque = deque()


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
        coast_sigma_v: float = 0.1,
        coast_after: float = 1.0,
        max_position_sigma: float = 1.0,
        position_timeout: float | None = None,
        heading_timeout: float | None = 1.0,
    ) -> None:
        self.n = _check_n(n)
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
        self.coast_var_v = coast_sigma_v**2
        self.coast_after = coast_after
        self.max_position_sigma = float(max_position_sigma)
        self.position_timeout = _check_timeout("position_timeout", position_timeout)
        self.heading_timeout = _check_timeout("heading_timeout", heading_timeout)
        self.reset()

    def reset(self) -> None:
        """Forget every measurement."""
        self._f = [_RobotEKF() for _ in range(self.n)]
        self._t_pos = [-math.inf] * self.n
        self._t_yaw = [-math.inf] * self.n
        self._has_yaw = [False] * self.n
        self._has_pos = [False] * self.n
        self._pending: dict[int, tuple[float, float]] = {}
        self._seen_all = False

    # ------------------------------------------------------------------ model
    def _input(self, f: _RobotEKF, t: float) -> tuple[tuple[float, float, float], bool]:
        """The body velocity to predict with, and whether it is known (odometry or command)."""
        if t - f.u_t <= self.odometry_timeout:
            return f.u, True
        return f.u_cmd, f.has_cmd

    def _predict(self, f: _RobotEKF, t: float) -> None:
        h = t - f.t
        if h <= 0 or f.x is None:
            f.t = max(f.t, t)
            return
        (v, vy, w), known = self._input(f, f.t)
        x, y, th = f.x
        thm = th + 0.5 * w * h
        c, s = math.cos(thm), math.sin(thm)
        dx = (v * c - vy * s) * h
        dy = (v * s + vy * c) * h
        f.x = [x + dx, y + dy, _wrap(th + w * h)]
        # F = I + [[0,0,-dy],[0,0,dx],[0,0,0]]; P <- F P F^T + Q
        a, b = -dy, dx
        pxx, pxy, pxt, pyy, pyt, ptt = f.P
        nxt = pxt + a * ptt
        nyt = pyt + b * ptt
        nxx = pxx + 2 * a * pxt + a * a * ptt
        nxy = pxy + a * pyt + b * pxt + a * b * ptt
        nyy = pyy + 2 * b * pyt + b * b * ptt
        h2 = h * h
        # odometry noise (held reading: error grows with h) plus random-walk densities
        qxy_density = self.q_xy if known else self.q_xy_no_input
        qv = self.sv2 * h2 + qxy_density * h
        qvy = (self.sv2 * h2 if vy != 0.0 else 0.0) + qxy_density * h
        qpar, qperp = qv, qvy
        # speed noise lies along the heading; lateral only the random walk (and vy noise)
        qxx = qpar * c * c + qperp * s * s
        qyy = qpar * s * s + qperp * c * c
        qxy = (qpar - qperp) * c * s
        qtt = self.sw2 * h2 + (self.q_yaw if known else self.q_yaw_no_input) * h
        # a long gap in the fixes: the persistent velocity error adds up (zero for short gaps)
        g1 = t - f.t_fix - self.coast_after
        if g1 > 0.0:
            g0 = f.t - f.t_fix - self.coast_after
            drift = self.coast_var_v * (g1 * g1 - (g0 * g0 if g0 > 0.0 else 0.0))
            qxx += drift
            qyy += drift
        f.P = [nxx + qxx, nxy + qxy, nxt, nyy + qyy, nyt, ptt + qtt]
        f.t = t

    def _remember(self, f: _RobotEKF) -> None:
        hist = f.hist
        if hist and hist[-1][0] >= f.t:
            hist.pop()  # same time: keep the latest (corrected) state only
        hist.append((f.t, f.x[0], f.x[1], f.x[2]))
        while f.hist and f.hist[0][0] < f.t - self.history_s:
            f.hist.popleft()

    def _past(self, f: _RobotEKF, t: float) -> tuple[float, float, float] | None:
        """The state estimate at an earlier time ``t`` (interpolated), or None if too old."""
        hist = f.hist
        if not hist or t < hist[0][0]:
            return None
        if t >= hist[-1][0]:
            return hist[-1][1:]
        prev = hist[0]
        for rec in hist:
            if rec[0] >= t:
                if rec[0] == prev[0]:
                    return rec[1:]
                a = (t - prev[0]) / (rec[0] - prev[0])
                dth = _wrap(rec[3] - prev[3])
                return (
                    prev[1] + a * (rec[1] - prev[1]),
                    prev[2] + a * (rec[2] - prev[2]),
                    _wrap(prev[3] + a * dth),
                )
            prev = rec
        return prev[1:]

    def _correct_pos(self, f: _RobotEKF, zx: float, zy: float, ref) -> None:
        r = self.gps_var
        pxx, pxy, pxt, pyy, pyt, ptt = f.P
        ex, ey = zx - ref[0], zy - ref[1]
        sxx, sxy, syy = pxx + r, pxy, pyy + r
        det = sxx * syy - sxy * sxy
        ixx, ixy, iyy = syy / det, -sxy / det, sxx / det
        if self.gate2 is not None:
            d2 = ex * (ixx * ex + ixy * ey) + ey * (ixy * ex + iyy * ey)
            if d2 > self.gate2:
                return
        # the gap is counted from when a fix was fused, not from its stamp: a steady stream of
        # late fixes (GPS latency) is no gap
        if f.t > f.t_fix:
            f.t_fix = f.t
        # K = P H^T S^-1, H = [I2 0]; rows of P H^T: (pxx, pxy), (pxy, pyy), (pxt, pyt)
        k00, k01 = pxx * ixx + pxy * ixy, pxx * ixy + pxy * iyy
        k10, k11 = pxy * ixx + pyy * ixy, pxy * ixy + pyy * iyy
        k20, k21 = pxt * ixx + pyt * ixy, pxt * ixy + pyt * iyy
        x = f.x
        f.x = [x[0] + k00 * ex + k01 * ey, x[1] + k10 * ex + k11 * ey,
               _wrap(x[2] + k20 * ex + k21 * ey)]
        # P <- (I - K H) P
        f.P = [
            pxx - (k00 * pxx + k01 * pxy),
            pxy - (k00 * pxy + k01 * pyy),
            pxt - (k00 * pxt + k01 * pyt),
            pyy - (k10 * pxy + k11 * pyy),
            pyt - (k10 * pxt + k11 * pyt),
            ptt - (k20 * pxt + k21 * pyt),
        ]

    def _correct_yaw(self, f: _RobotEKF, z: float, ref_yaw: float, r: float) -> None:
        pxx, pxy, pxt, pyy, pyt, ptt = f.P
        e = _wrap(z - ref_yaw)
        s = ptt + r
        if self.gate2 is not None and e * e / s > self.gate2:
            return
        kx, ky, kt = pxt / s, pyt / s, ptt / s
        x = f.x
        f.x = [x[0] + kx * e, x[1] + ky * e, _wrap(x[2] + kt * e)]
        f.P = [pxx - kx * pxt, pxy - kx * pyt, pxt - kx * ptt,
               pyy - ky * pyt, pyt - ky * ptt, ptt - kt * ptt]

    # ------------------------------------------------------------------ interface
    def command(self, t: float, body_velocity: ArrayLike) -> None:
        """Tell the filter the commanded body velocities ``(n, 3)`` (vx, vy, omega) or
        ``(n, 2)`` (v, omega), used for prediction when a robot has no recent odometry."""
        V = np.asarray(body_velocity, dtype=float)
        if V.shape == (self.n, 2):
            V = np.column_stack([V[:, 0], np.zeros(self.n), V[:, 1]])
        if V.shape != (self.n, 3):
            raise ValueError(
                f"body_velocity: expected shape ({self.n}, 3) or ({self.n}, 2), got {V.shape}"
            )
        V = np.where(np.isfinite(V), V, 0.0)
        for i, f in enumerate(self._f):
            self._predict(f, t)  # the old command applies up to t
            f.u_cmd = (float(V[i, 0]), float(V[i, 1]), float(V[i, 2]))
            f.has_cmd = True

    def update(self, t: float, measurements: Iterable[Measurement]) -> NDArray[np.float64]:
        """Fuse the measurements that arrived by ``t``; return ``R_hat`` at ``t``."""
        ms = sorted(measurements, key=_stamp)
        for m in ms:
            i = _robot(m, self.n)
            f = self._f[i]
            tm = min(m.t, t)
            if isinstance(m, OdometryReading):
                if tm >= f.u_t:
                    self._predict(f, max(tm, f.t))
                    f.u = (m.v, m.vy, m.omega)
                    f.u_t = tm
                continue
            if f.x is None:
                self._init(f, i, m, tm, t)
                continue
            late = tm < f.t - 1e-9
            if late:
                ref = self._past(f, tm)
                if ref is None:
                    continue  # older than the history: useless
            else:
                self._predict(f, tm)
                ref = f.x
            if isinstance(m, GPSFix):
                self._correct_pos(f, m.x, m.y, ref)
                self._t_pos[i] = max(self._t_pos[i], tm)
            elif isinstance(m, CompassReading):
                if not self._has_yaw[i]:
                    f.x[2] = _wrap(m.yaw)
                    f.P[5] = self.compass_var
                    self._has_yaw[i] = True
                else:
                    self._correct_yaw(f, m.yaw, ref[2], self.compass_var)
                self._t_yaw[i] = max(self._t_yaw[i], tm)
            elif isinstance(m, PoseReading):
                self._correct_pos(f, m.x, m.y, ref)
                ref2 = self._past(f, tm) if late else f.x
                self._correct_yaw(f, m.yaw, (ref2 or f.x)[2], self.compass_var)
                self._has_yaw[i] = True
                self._t_pos[i] = max(self._t_pos[i], tm)
                self._t_yaw[i] = max(self._t_yaw[i], tm)
        return self._predict_all(t)

    def _init(self, f: _RobotEKF, i: int, m: Measurement, tm: float, t: float) -> None:
        if isinstance(m, GPSFix):
            f.x = [m.x, m.y, 0.0]
            f.P = [self.gps_var, 0.0, 0.0, self.gps_var, 0.0, self.initial_var_yaw]
            f.t_fix = t  # fused now (a gap counts from fusion, as in _correct_pos)
            self._has_pos[i] = True
            self._t_pos[i] = tm
        elif isinstance(m, PoseReading):
            f.x = [m.x, m.y, _wrap(m.yaw)]
            f.P = [self.gps_var, 0.0, 0.0, self.gps_var, 0.0, self.compass_var]
            f.t_fix = t  # fused now (a gap counts from fusion, as in _correct_pos)
            self._has_pos[i] = self._has_yaw[i] = True
            self._t_pos[i] = self._t_yaw[i] = tm
        elif isinstance(m, CompassReading):
            # no position yet: remember the heading for when the first fix arrives
            f.x = None
            self._pending_yaw(i, m.yaw, tm)
            return
        f.t = tm
        pend = self._pending.pop(i, None)
        if pend is not None and not self._has_yaw[i]:
            f.x[2] = pend[0]
            f.P[5] = self.compass_var
            self._has_yaw[i] = True
            self._t_yaw[i] = pend[1]
        self._remember(f)

    def _pending_yaw(self, i: int, yaw: float, tm: float) -> None:
        self._pending[i] = (_wrap(yaw), tm)

    def _predict_all(self, t: float) -> NDArray[np.float64]:
        out = np.full(3 * self.n, np.nan)
        for i, f in enumerate(self._f):
            if f.x is None:
                continue
            self._predict(f, t)
            self._remember(f)  # one history record per robot and tick, for late fixes
            out[3 * i], out[3 * i + 1] = f.x[0], f.x[1]
            if self._has_yaw[i]:
                out[3 * i + 2] = f.x[2]
        return out

    @property
    def ready(self) -> bool:
        """Every robot has a position and a heading."""
        return all(f.x is not None for f in self._f) and all(self._has_yaw)

    def age(self, t: float) -> NDArray[np.float64]:
        """Seconds since each robot's last absolute measurement (older of position, heading)."""
        return t - np.minimum(np.array(self._t_pos), np.array(self._t_yaw))

    def max_age(self, t: float) -> float:
        """``age(t).max()`` on plain floats (the servo loop asks every tick)."""
        return t - min(min(self._t_pos), min(self._t_yaw))

    def position_sigma(self) -> NDArray[np.float64]:
        """Each robot's one-sigma position uncertainty, m: the square root of the largest
        eigenvalue of its 2x2 position covariance, shape (n,) (NaN if unseen)."""
        return np.array([_position_sigma(f.P) if f.x is not None else math.nan
                         for f in self._f])

    def fault(self, t: float) -> str | None:
        """None while the estimate is fit to control with at ``t``, else why not.

        In order: a robot not seen yet (no position, or no heading); a heading older than
        ``heading_timeout``; a position fix older than ``position_timeout``; the robot with
        the largest position uncertainty if it is over ``max_position_sigma``. Judged on the
        state of the last :meth:`update` (call it with that update's ``t``).
        """
        t_pos, t_yaw = self._t_pos, self._t_yaw
        if not self._seen_all:
            if not self.ready:
                return _never_seen(t_pos, t_yaw) or "not every robot seen yet"
            self._seen_all = True  # until reset: robots are never forgotten
        if t - min(t_yaw) > self.heading_timeout:
            return _too_old(t, t_yaw, self.heading_timeout, "heading")
        if t - min(t_pos) > self.position_timeout:
            return _too_old(t, t_pos, self.position_timeout, "position fix")
        bound2 = self.max_position_sigma * self.max_position_sigma
        for f in self._f:
            P = f.P
            if not P[0] + P[3] <= bound2:  # the trace bounds the largest eigenvalue (NaN: out)
                break
        else:
            return None
        worst, sigma = 0, 0.0
        for i, f in enumerate(self._f):
            s_i = _position_sigma(f.P)
            if not math.isfinite(s_i):
                return f"robot {i + 1}: position covariance not finite"
            if s_i > sigma:
                worst, sigma = i, s_i
        if sigma <= self.max_position_sigma:
            return None
        gap = t - self._f[worst].t_fix
        return (f"robot {worst + 1}: position uncertainty {sigma:.2f} m over the "
                f"{_g(self.max_position_sigma)} m bound (no position fix fused for {_g(gap)} s)")

    def covariance(self) -> NDArray[np.float64]:
        """Per-robot 3x3 covariances of ``(x, y, yaw)``, shape (n, 3, 3) (NaN if unseen)."""
        out = np.full((self.n, 3, 3), np.nan)
        for i, f in enumerate(self._f):
            if f.x is None:
                continue
            a, b, c, d, e, g = f.P
            out[i] = [[a, b, c], [b, d, e], [c, e, g]]
        return out
