"""A cluster-space estimator: one extended Kalman filter over the whole cluster.

Its state is the cluster vector ``C`` with its ``N x N`` covariance, not each robot's pose.
Every robot's GPS fix and compass reading is a measurement of ``INVKIN(C)``, with the rows of
``J^-1(C)`` as its Jacobian. Between measurements the state moves with the commanded (or
odometry-measured) robot velocities mapped into cluster space, ``dC = J(R) dR``.

Working in cluster space lets each kind of variable have its own process noise. A formation
that holds its shape (the controller commands ``p``, ``q``, ``beta`` constant) changes shape
only by the loop's small tracking errors. So ``q_shape`` can be small, and the filter averages
the shape over many fixes of every robot, while the cluster's position and orientation follow
the motion as fast as ``q_position`` and ``q_orientation`` allow. A per-robot filter cannot do
this: the shape is a difference of robot positions, each smoothed only as much as its own
motion allows.

Measurements are fused in the order of their stamps. One that is older than the state (late)
is fused as if taken now (the paper's sensors have no latency; the per-robot
:class:`~clusterspace.models.FusedEstimator` handles late fixes exactly).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import SingularConfigurationError, wrap_angle
from clusterspace.kinematics.cluster import Cluster
from clusterspace.models.sensors import (
    CompassReading,
    GPSFix,
    Measurement,
    MeasurementBatch,
    OdometryReading,
    PoseReading,
    batches_of,
)

__all__ = ["ClusterEstimator"]

#: The variable kinds of a cluster (``cluster.kinds``), each with its own process noise.
KINDS = ("position", "orientation", "relative", "shape")


class ClusterEstimator:
    """One extended Kalman filter of the cluster vector, fed by every robot's fixes.

    Parameters
    ----------
    cluster : Cluster
        The cluster the robots form (its ENU form is used inside; the estimate is the robot
        vector ``R_hat``, ENU, like the other estimators').
    gps_sigma : float
        Per-axis GPS noise, m (default: the paper's 0.95 m CEP, 0.807 m).
    compass_sigma : float
        Compass noise, rad (default 5 deg).
    q_position, q_orientation, q_relative, q_shape : float
        Process noise densities of each kind of cluster variable (``cluster.kinds``), in
        unit^2/s (m^2/s for lengths, rad^2/s for angles: ``q_shape`` is one density for both,
        so an angle shape variable of a 10 m formation is held about 100x more loosely than
        its lengths): how far each strays per second from where the commanded velocities take
        it. The default shape density is a hundredth of the position one: a held formation.
        They add to the propagated covariance, ``P = F P F^T + G Q_odo G^T + diag(Q) dt``:
        ``F`` carries each robot's heading error into its displacement (what makes a
        heading error a position and shape drift) and ``Q_odo`` is the odometry's noise.
    odometry_sigma_v, odometry_sigma_omega : float
        Noise of one odometry reading, m/s and rad/s (as for
        :class:`~clusterspace.models.FusedEstimator`); a prediction step of ``dt`` on
        odometry adds ``(sigma dt)^2`` to the robot's displacement in robot space.
    odometry_timeout : float
        Odometry older than this, s, is no longer used for prediction; the command is.
    position_timeout, heading_timeout : float or None
        Age, s, beyond which a robot's last position fix or heading makes the estimate unfit
        to control with (:meth:`fault`); None: never.
    formation : array_like, shape (N,), optional
        The commanded formation the robots start in: a cluster vector (in ``cluster``'s angle
        convention) whose shape variables
        are a prior on the shape, fused with the first fixes. It is worth many fixes: for
        paper-fig7's p, a shape known to 0.1 m from placing the robots is the information of
        about 26 s of the paper's GPS. Only its shape entries are read.
    formation_sigma_m, formation_sigma_rad : float
        How well the robots were placed in that formation: the prior's standard deviation on
        each length and each angle shape variable.
    placement_sigma_m, placement_sigma_rad : float, optional
        How well each robot was placed instead, per axis (m) and on its heading (rad): the
        shape prior is then this placement error mapped through the shape rows of ``J``
        (a full covariance, the shape variables correlated as the robots make them), in
        place of ``formation_sigma_*``.

    Examples
    --------
    >>> import math, clusterspace as cs
    >>> from clusterspace.models.sensors import GPSFix, CompassReading
    >>> est = ClusterEstimator(cs.cluster("line2"))
    >>> fixes = [GPSFix(0, 0.0, 2.0, 0.0), GPSFix(1, 0.0, -2.0, 0.0),
    ...          CompassReading(0, 0.0, 0.0), CompassReading(1, 0.0, math.pi)]
    >>> est.update(0.0, fixes).round(6).tolist(), est.ready
    ([2.0, 0.0, 0.0, -2.0, 0.0, 3.141593], True)
    """

    def __init__(
        self,
        cluster: Cluster,
        *,
        gps_sigma: float = 0.95 / 1.1774,
        compass_sigma: float = math.radians(5.0),
        q_position: float = 2e-3,
        q_orientation: float = 1e-4,
        q_relative: float = 1e-4,
        q_shape: float = 2e-5,
        odometry_sigma_v: float = 0.02,
        odometry_sigma_omega: float = 0.02,
        odometry_timeout: float = 0.5,
        position_timeout: float | None = 1.0,
        heading_timeout: float | None = 1.0,
        formation: ArrayLike | None = None,
        formation_sigma_m: float = 0.1,
        formation_sigma_rad: float = math.radians(1.0),
        placement_sigma_m: float | None = None,
        placement_sigma_rad: float | None = None,
    ) -> None:
        if not isinstance(cluster, Cluster):
            raise ValueError(f"cluster: expected a Cluster, got {type(cluster).__name__}")
        self.cluster = cluster if cluster.convention == "enu" else cluster.with_convention("enu")
        self.n = self.cluster.n
        if self.cluster.m != 3:
            raise ValueError(f"cluster: expected planar robots (x, y, heading), got "
                             f"{self.cluster.m} variables per robot")
        self.gps_var = _positive(gps_sigma, "gps_sigma") ** 2
        self.compass_var = _positive(compass_sigma, "compass_sigma") ** 2
        q = {"position": q_position, "orientation": q_orientation, "relative": q_relative,
             "shape": q_shape}
        for kind, v in q.items():
            if not (isinstance(v, int | float) and 0 <= v < math.inf):
                raise ValueError(f"q_{kind}: expected a non-negative density, got {v!r}")
        self.q = q
        self._Q = np.array([float(q[k]) for k in self.cluster.kinds])
        self.odometry_var = np.array([_non_negative(odometry_sigma_v, "odometry_sigma_v"),
                                      _non_negative(odometry_sigma_omega,
                                                    "odometry_sigma_omega")]) ** 2
        self.odometry_timeout = _positive(odometry_timeout, "odometry_timeout")
        from clusterspace.models.estimators import _check_timeout

        self.position_timeout = _check_timeout("position_timeout", position_timeout)
        self.heading_timeout = _check_timeout("heading_timeout", heading_timeout)
        self._angle = self.cluster.angle_mask
        self._shape = np.flatnonzero(np.array(self.cluster.kinds) == "shape")
        self.formation: NDArray[np.float64] | None = None
        if formation is not None:
            f = np.asarray(formation, dtype=float)
            if f.shape == (self.cluster.size,):
                f = cluster._c_in(f)  # from the given cluster's angle convention to ENU
            if f.shape != (self.cluster.size,) or not np.isfinite(f[self._shape]).all():
                raise ValueError(f"formation: expected a cluster vector of shape "
                                 f"({self.cluster.size},) with finite shape variables, got "
                                 f"{np.array2string(f, precision=3)}")
            self.formation = f
        sig_m = _positive(formation_sigma_m, "formation_sigma_m")
        sig_rad = _positive(formation_sigma_rad, "formation_sigma_rad")
        self._formation_var = np.where(self._angle[self._shape], sig_rad, sig_m) ** 2
        if (placement_sigma_m is None) != (placement_sigma_rad is None):
            raise ValueError("placement_sigma_m, placement_sigma_rad: give both or neither")
        if placement_sigma_m is not None and self.formation is not None:
            pm = _positive(placement_sigma_m, "placement_sigma_m")
            pr = _positive(placement_sigma_rad, "placement_sigma_rad")
            J = self.cluster.jacobian(self.cluster.inverse(self.formation))[self._shape]
            self._formation_var = (J * np.tile([pm**2, pm**2, pr**2], self.n)) @ J.T
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every measurement."""
        n = self.n
        self._C: NDArray[np.float64] | None = None  # cluster vector, once every robot is seen
        self._P = np.zeros((self.cluster.size, self.cluster.size))
        self._t = -math.inf
        self._first = np.full(3 * n, np.nan)  # latest fixes before the filter starts
        self._t_pos = np.full(n, -math.inf)
        self._t_yaw = np.full(n, -math.inf)
        self._cmd = np.zeros((n, 3))  # commanded body velocities (vx, vy, omega)
        self._odo = np.zeros((n, 3))
        self._t_odo = np.full(n, -math.inf)

    @property
    def ready(self) -> bool:
        """Every robot has been seen (position and heading): the filter runs."""
        return self._C is not None

    def covariance(self) -> NDArray[np.float64]:
        """The cluster vector's covariance, ``(N, N)`` (NaN before :attr:`ready`)."""
        return self._P.copy() if self.ready else np.full(self._P.shape, np.nan)

    def estimate(self) -> NDArray[np.float64]:
        """The current ``R_hat`` (no update); NaN entries for robots not seen yet."""
        if self._C is None:
            return self._first.copy()
        return self.cluster.inverse(self._C)

    # --------------------------------------------------------------- inputs
    def command(self, t: float, body_velocity: ArrayLike) -> None:
        """Tell the filter the commanded body velocities ``(n, 3)`` (vx, vy, omega) or
        ``(n, 2)`` (v, omega), used for prediction when a robot has no recent odometry."""
        from clusterspace.models.estimators import body_velocities

        V = body_velocities(body_velocity, self.n)
        self._predict(float(t))  # the old command applies up to t
        self._cmd = np.where(np.isfinite(V), V, 0.0)

    def update(self, t: float, measurements: Iterable[Measurement | MeasurementBatch]
               ) -> NDArray[np.float64]:
        """Fuse the measurements that arrived by ``t`` (in stamp order); ``R_hat`` at ``t``."""
        t = float(t)
        batches = batches_of(measurements, (GPSFix, CompassReading, PoseReading,
                                                          OdometryReading))
        for b in batches:
            if b.robot.size and (b.robot.min() < 0 or b.robot.max() >= self.n):
                raise ValueError(f"measurement robot: expected an index in [0, {self.n}), got "
                                 f"{b.robot.tolist()}")
        for b in sorted(batches, key=lambda b: b.t):  # stable: arrival order among equals
            self._fuse(b, min(b.t, t))
        self._predict(t)
        return self.estimate()

    # ----------------------------------------------------------------- health
    def age(self, t: float) -> NDArray[np.float64]:
        """Seconds since each robot's last position fix or heading, the older; inf if never."""
        return t - np.minimum(self._t_pos, self._t_yaw)

    def max_age(self, t: float) -> float:
        """``age(t).max()``."""
        return float(self.age(t).max())

    def fault(self, t: float) -> str | None:
        """None while every robot's fix and heading are fresh, else why not (naming it)."""
        from clusterspace.models.estimators import _never_seen, _too_old

        if not (np.isfinite(self._t_pos).all() and np.isfinite(self._t_yaw).all()):
            return _never_seen(self._t_pos, self._t_yaw)
        return (_too_old(t, self._t_pos, self.position_timeout, "position fix")
                or _too_old(t, self._t_yaw, self.heading_timeout, "heading"))

    # -------------------------------------------------------------- the filter
    def _fuse(self, b: MeasurementBatch, tm: float) -> None:
        i, v = b.robot, np.asarray(b.values, dtype=float)
        ok = np.isfinite(v).all(axis=1)  # a NaN or inf reading carries nothing: dropped
        if not ok.all():
            i, v = i[ok], v[ok]
        if not i.size:
            return
        if b.kind is OdometryReading:
            newer = tm >= self._t_odo[i]
            self._predict(tm)
            self._odo[i[newer]] = v[newer][:, [0, 2, 1]]  # (v, omega, vy) -> (vx, vy, omega)
            self._t_odo[i[newer]] = tm
            return
        rows, z, var = [], [], []
        if b.kind in (GPSFix, PoseReading):
            rows += [3 * i, 3 * i + 1]
            z += [v[:, 0], v[:, 1]]
            var += [np.full(i.size, self.gps_var)] * 2
            self._t_pos[i] = np.maximum(self._t_pos[i], tm)
        if b.kind in (CompassReading, PoseReading):
            rows.append(3 * i + 2)
            z.append(v[:, -1])
            var.append(np.full(i.size, self.compass_var))
            self._t_yaw[i] = np.maximum(self._t_yaw[i], tm)
        rows_a, z_a, var_a = np.concatenate(rows), np.concatenate(z), np.concatenate(var)
        if self._C is None:
            self._first[rows_a] = z_a
            if np.isfinite(self._first).all():
                self._start(tm)
            return
        self._predict(tm)
        self._correct(rows_a, z_a, var_a)

    def _start(self, t: float) -> None:
        """Begin at the first complete set of fixes: ``C = KIN(R)``, ``P = J P_R J^T``."""
        R = self._first.copy()
        try:
            C = self.cluster.forward(R)
            J = self.cluster.jacobian(R)
        except SingularConfigurationError:
            return  # wait for fixes away from the singular configuration
        var = np.tile([self.gps_var, self.gps_var, self.compass_var], self.n)
        self._C, self._P, self._t = C, (J * var) @ J.T, t
        if self.formation is not None:
            # the commanded formation as a measurement of the shape variables themselves
            H = np.eye(self.cluster.size)[self._shape]
            y = self.formation[self._shape] - C[self._shape]
            y[self._angle[self._shape]] = wrap_angle(y[self._angle[self._shape]])
            self._update(H, y, self._formation_var)

    def _predict(self, t: float) -> None:
        """Move the state to ``t`` with each robot's odometry (if recent) or command.

        The step is taken in robot space and mapped back, ``C' = KIN(R + dt dR)``, and the
        covariance goes with it: ``F = J(R') F_R J^-1(C)``, where ``F_R`` turns a heading
        error into a displacement error (``d(dx)/dth = -dy``, ``d(dy)/dth = dx``); the
        odometry's noise enters in robot space, ``J(R') Q_odo J(R')^T``."""
        if self._C is None or t <= self._t:
            return
        dt = t - self._t
        n = self.n
        fresh = (self._t - self._t_odo) <= self.odometry_timeout
        V = np.where(fresh[:, None], self._odo, self._cmd)
        try:
            R = self.cluster.inverse(self._C)
            Jinv = self.cluster.inverse_jacobian(self._C)
        except SingularConfigurationError:
            return self._coast(dt, t)
        th = R[2::3]
        c, s = np.cos(th), np.sin(th)
        step = np.empty(3 * n)  # the robots' displacements over dt
        step[0::3] = dt * (c * V[:, 0] - s * V[:, 1])
        step[1::3] = dt * (s * V[:, 0] + c * V[:, 1])
        step[2::3] = dt * V[:, 2]
        step = np.where(np.isfinite(step), step, 0.0)
        R1 = R + step
        try:
            C1 = self.cluster.forward(R1)
            J1 = self.cluster.jacobian(R1)
        except SingularConfigurationError:
            return self._coast(dt, t)
        F_R = np.eye(3 * n)
        F_R[0::3, 2::3][np.diag_indices(n)] = -step[1::3]
        F_R[1::3, 2::3][np.diag_indices(n)] = step[0::3]
        F = J1 @ F_R @ Jinv
        # odometry noise in the world frame: the speed's along the heading, a sideways
        # speed's (robots that move sideways) across it, the turn rate's on the heading
        sv, sw = self.odometry_var * dt**2
        # per fresh robot i, the 2 x 2 block sv (a a^T + [sideways] b b^T) on its x, y entries
        # (a = (cos, sin) along the heading, b = (-sin, cos) across it) and sw on its heading
        i = np.flatnonzero(fresh)
        ci, si = c[i], s[i]
        side = V[i, 1] != 0.0
        xy = sv * (ci * si + side * (-si * ci))
        Q_R = np.zeros((3 * n, 3 * n))
        Q_R[3 * i, 3 * i] = sv * (ci * ci + side * (si * si))
        Q_R[3 * i + 1, 3 * i + 1] = sv * (si * si + side * (ci * ci))
        Q_R[3 * i, 3 * i + 1] = xy
        Q_R[3 * i + 1, 3 * i] = xy
        Q_R[3 * i + 2, 3 * i + 2] = sw
        self._C = C1
        self._P = F @ self._P @ F.T + J1 @ Q_R @ J1.T + np.diag(self._Q * dt)
        self._P = 0.5 * (self._P + self._P.T)
        self._t = t
        return None

    def _coast(self, dt: float, t: float) -> None:
        """No usable linearization: hold the state, let the uncertainty grow."""
        self._P = self._P + np.diag(self._Q * dt)
        self._t = t

    def _correct(self, rows: NDArray[np.intp], z: NDArray[np.float64],
                 var: NDArray[np.float64]) -> None:
        """The EKF update with the robot-space measurements ``z`` of entries ``rows``."""
        try:
            h = self.cluster.inverse(self._C)[rows]
            H = self.cluster.inverse_jacobian(self._C)[rows]
        except SingularConfigurationError:
            return  # no usable linearization here: coast on the prediction
        y = z - h
        heading = rows % 3 == 2
        y[heading] = wrap_angle(y[heading])
        self._update(H, y, var)

    def _update(self, H: NDArray[np.float64], y: NDArray[np.float64],
                var: NDArray[np.float64]) -> None:
        """The Kalman update with innovation ``y``, Jacobian ``H`` and the measurement noise
        ``var``: variances (independent measurements) or a covariance matrix."""
        noise = np.diag(var) if var.ndim == 1 else var
        S = H @ self._P @ H.T + noise
        K = np.linalg.solve(S, H @ self._P).T  # P H^T S^-1 (S symmetric)
        IKH = np.eye(self.cluster.size) - K @ H
        self._C = self._wrapped(self._C + K @ y)
        self._P = IKH @ self._P @ IKH.T + K @ noise @ K.T  # Joseph form: stays symmetric
        self._P = 0.5 * (self._P + self._P.T)

    def _wrapped(self, C: NDArray[np.float64]) -> NDArray[np.float64]:
        C = C.copy()
        C[self._angle] = wrap_angle(C[self._angle])
        return C

    def describe(self) -> dict[str, Any]:
        """The configuration as plain data."""
        return {"type": "cluster", "cluster": self.cluster.name, "gps_var": self.gps_var,
                "compass_var": self.compass_var, **{f"q_{k}": v for k, v in self.q.items()},
                "formation_prior": self.formation is not None}


def _non_negative(v: float, name: str) -> float:
    if not (isinstance(v, int | float) and 0 <= v < math.inf):
        raise ValueError(f"{name}: expected a non-negative number, got {v!r}")
    return float(v)


def _positive(v: float, name: str) -> float:
    if not (isinstance(v, int | float) and 0 < v < math.inf):
        raise ValueError(f"{name}: expected a positive number, got {v!r}")
    return float(v)
