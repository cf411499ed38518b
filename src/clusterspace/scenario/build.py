"""From a validated scenario to running parts: unit and convention conversion, then the
control layer's controller (with the obstacle, avoidance and template sections' supervisor) and
desired motion, the models layer's robots, sensors, estimator and adapter, and the servo loop's
:class:`~clusterspace.loop.Session` around a plant the caller chooses (the simulator's,
:func:`clusterspace.sim.build_session`, or robots over ROS 2).

Scenario files give angles in degrees in their ``heading_convention``; everything built here is
ENU, SI, radians. A heading (``thc``, robot yaw) given as compass ``h`` becomes
``yaw = pi/2 - h``; relative orientations and signed shape angles (``phi_i``, ``beta``) change
sign; angular rates of either kind change sign.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clusterspace.base import wrap_angle
from clusterspace.scenario.navigation import FieldSeekConfig, make_field_sensor, make_navigator
from clusterspace.scenario.schema import (
    CircleConfig,
    RegulationConfig,
    RobotPathConfig,
    Scenario,
    TimeTableConfig,
    WaypointsConfig,
    load_scenario,
)
from clusterspace.scenario.sections import FORCE_LAWS, AvoidanceConfig, expand_kind_gains
from clusterspace.scenario.sections3d import (
    ATTITUDE_MODELS,
    HelixConfig,
    MovesConfig,
    TumbleConfig,
)

if TYPE_CHECKING:
    from clusterspace.loop import Plant, Session

__all__ = [
    "RobotPath",
    "as_scenario",
    "build_session",
    "cluster_rates",
    "cluster_values",
    "formation_values",
    "initial_poses",
    "make_body",
    "make_cluster",
    "make_controller",
    "make_desired",
    "make_desired_3d",
    "make_estimator",
    "make_estimator_3d",
    "make_force_controller",
    "make_membership",
    "make_obstacles",
    "make_robot",
    "make_robot_3d",
    "make_robot_path",
    "make_sensors",
    "make_sensors_3d",
    "supervise",
]


def as_scenario(scenario: Scenario | str | Path) -> Scenario:
    """``scenario`` itself, or the scenario a bundled name or TOML path gives."""
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def make_cluster(sc: Scenario) -> Any:
    """The scenario's cluster definition (ENU)."""
    from clusterspace.kinematics import cluster

    return cluster(sc.cluster, **sc.cluster_params)


def _var(cl: Any, name: str) -> Any:
    return cl.cluster_variables[cl.index(name)]


def cluster_values(cl: Any, values: dict[str, float], convention: str) -> dict[str, float]:
    """Cluster variable values from a scenario file (degrees, ``convention``) in ENU SI."""
    out = {}
    for name, v in values.items():
        var = _var(cl, name)
        if not var.is_angle:
            out[name] = float(v)
            continue
        a = math.radians(v)
        if convention == "compass":
            if var.compass == "heading":
                a = math.pi / 2 - a
            elif var.compass == "negate":
                a = -a
        out[name] = float(wrap_angle(a))
    return out


def cluster_rates(cl: Any, rates: dict[str, float], convention: str) -> dict[str, float]:
    """Cluster variable rates from a scenario file (deg/s, ``convention``) in ENU SI."""
    out = {}
    for name, v in rates.items():
        var = _var(cl, name)
        if not var.is_angle:
            out[name] = float(v)
            continue
        a = math.radians(v)
        if convention == "compass" and var.compass in ("heading", "negate"):
            a = -a
        out[name] = a
    return out


def heading_to_yaw(h_deg: float, convention: str) -> float:
    """A robot heading from a scenario file (degrees) as ENU yaw (rad)."""
    a = math.radians(h_deg)
    return float(wrap_angle(math.pi / 2 - a if convention == "compass" else a))


def _vector(cl: Any, values: dict[str, float], default: np.ndarray | None = None) -> np.ndarray:
    C = np.zeros(cl.cluster_size) if default is None else np.array(default, dtype=float)
    for k, v in values.items():
        C[cl.index(k)] = v
    return C


def formation_values(cl: Any, spec: Any, convention: str) -> dict[str, float]:
    """The orientation and shape variables (ENU SI) of a formation
    (:class:`~clusterspace.scenario.sections.FormationConfig`), by forward kinematics of its
    layout turned to its heading; ``{}`` for None."""
    from clusterspace.scenario.sections import formation_positions

    if spec is None:
        return {}
    yaw = heading_to_yaw(spec.heading, convention)
    c, s = math.cos(yaw), math.sin(yaw)
    P = formation_positions(spec, cl.n)
    R = np.zeros((cl.n, 3))
    R[:, 0] = c * P[:, 0] - s * P[:, 1]
    R[:, 1] = s * P[:, 0] + c * P[:, 1]
    R[:, 2] = yaw
    C = cl.forward(R.reshape(-1))
    return {v.name: float(C[i]) for i, v in enumerate(cl.cluster_variables)
            if v.kind in ("orientation", "shape")}


def initial_poses(sc: Scenario, cl: Any) -> np.ndarray:
    """The robots' initial poses ``R0`` (N,), ENU."""
    conv = sc.heading_convention
    if sc.initial.poses is not None and cl.p != 2:
        return _spatial_poses(sc)
    if sc.initial.poses is not None:
        R = []
        for x, y, h in sc.initial.poses:
            R += [float(x), float(y), heading_to_yaw(h, conv)]
        return np.array(R)
    C0 = _vector(cl, {**formation_values(cl, sc.initial.formation, conv),
                      **cluster_values(cl, dict(sc.initial.cluster or {}), conv)})
    try:
        return cl.inverse(C0)
    except ValueError as exc:
        raise ValueError(f"initial.cluster: {exc}") from None


#: Stream of the placement error's draws: apart from the sensors' so that placing the robots
#: exactly (0) leaves every other draw of a seed as it was.
_PLACEMENT_STREAM = 0x504C4143


def placed_poses(sc: Scenario, cl: Any) -> np.ndarray:
    """Where the simulated robots start: :func:`initial_poses` off by the placement error of
    ``[initial]`` (``placement_sigma_m`` per axis, ``placement_sigma_deg`` on the heading),
    drawn from the scenario's seed."""
    R = initial_poses(sc, cl)
    i = sc.initial
    if i.placement_sigma_m == 0 and i.placement_sigma_deg == 0:
        return R
    if cl.m != 3:
        raise ValueError("initial.placement_sigma_m, placement_sigma_deg: expected 0 for "
                         f"robots with {cl.m} variables (planar robots only)")
    rng = np.random.default_rng([sc.seed, _PLACEMENT_STREAM])
    sigma = np.tile([i.placement_sigma_m, i.placement_sigma_m,
                     math.radians(i.placement_sigma_deg)], cl.n)
    return R + sigma * rng.standard_normal(R.size)


# ------------------------------------------------------------------------------- parts
def make_robot(sc: Scenario, n: int) -> Any:
    """The scenario's robot model for ``n`` robots."""
    from clusterspace.models import DifferentialDriveRobot, HolonomicRobot

    r = sc.robots
    if r.model in _SPATIAL_MODELS:
        return make_robot_3d(sc, n)
    if r.model == "differential_drive":
        return DifferentialDriveRobot(
            n,
            lookahead=r.look_ahead,
            tau=r.velocity_time_constant,
            max_speed=r.max_speed,
            max_turn_rate=math.radians(r.max_turn_rate),
            max_accel=r.max_accel,
            max_angular_accel=math.radians(r.max_angular_accel),
            max_step=r.internal_step,
        )
    return HolonomicRobot(
        n,
        tau=r.velocity_time_constant,
        max_speed=r.max_speed,
        max_turn_rate=math.radians(r.max_turn_rate),
        max_accel=r.max_accel,
        max_step=r.internal_step,
    )


def make_sensors(sc: Scenario) -> list[Any]:
    """The scenario's sensor models (GPS, compass, odometry, field sampler), in that order."""
    from clusterspace.models import GPS, Compass, Odometry

    s = sc.sensors
    if sc.robots.model in _SPATIAL_MODELS:
        return make_sensors_3d(sc)
    out: list[Any] = []
    if s.gps is not None:
        g = s.gps
        out.append(GPS(g.rate_hz, g.cep_m, g.latency_s, g.dropout,
                       stagger=not g.synchronized, outages=[tuple(w) for w in g.outages],
                       correlated_sigma_m=g.correlated_sigma_m,
                       correlation_time_s=g.correlation_time_s,
                       common_fraction=g.common_fraction))
    if s.compass is not None:
        out.append(
            Compass(
                s.compass.rate_hz,
                math.radians(s.compass.sigma_deg),
                s.compass.latency_s,
                s.compass.dropout,
                bias_rad=math.radians(s.compass.bias_deg),
                hard_iron_rad=tuple(math.radians(v) for v in s.compass.hard_iron_deg),
                soft_iron_rad=tuple(math.radians(v) for v in s.compass.soft_iron_deg),
                disturbances=[(d.x, d.y, d.radius_m, math.radians(d.peak_deg))
                              for d in s.compass.disturbances],
                stagger=not s.compass.synchronized,
                outages=[tuple(w) for w in s.compass.outages],
            )
        )
    if s.odometry is not None:
        o = s.odometry
        out.append(
            Odometry(
                o.rate_hz,
                o.speed_sigma,
                math.radians(o.turn_sigma_deg),
                scale=o.scale,
                omega_bias=math.radians(o.turn_bias_deg),
                turn_scale=o.turn_scale,
                slip_sigma=o.slip_sigma,
                slip_time_s=o.slip_time_s,
                stagger=not o.synchronized,
            )
        )
    field = make_field_sensor(sc)
    if field is not None:
        out.append(field)
    return out


def make_estimator(sc: Scenario, n: int, cluster: Any = None, formation: Any = None) -> Any:
    """The scenario's estimator with its own timeouts; the fused and cluster ones are told the
    scenario's sensor noise (the fused one also its position-uncertainty bound). The cluster
    estimator needs ``cluster``, and with ``estimator.formation_prior`` the cluster vector the
    robots were placed in (the scenario's initial configuration), ``formation``."""
    from clusterspace.models import ClusterEstimator, FusedEstimator, RawEstimator, cep_to_sigma

    e = sc.estimator
    if sc.robots.model in _SPATIAL_MODELS:
        return make_estimator_3d(sc, n)
    heading_timeout = e.heading_timeout_s if e.heading_timeout_s is not None else e.timeout_s
    position_timeout = e.position_timeout_s if e.position_timeout_s is not None else e.timeout_s
    if e.type == "raw":
        return RawEstimator(n, position_timeout=position_timeout, heading_timeout=heading_timeout)
    s = sc.sensors
    kw: dict[str, Any] = {}
    if s.gps is not None and s.gps.cep_m > 0:
        kw["gps_sigma"] = cep_to_sigma(s.gps.cep_m)
    if s.compass is not None and s.compass.sigma_deg > 0:
        kw["compass_sigma"] = math.radians(s.compass.sigma_deg)
    if e.type == "cluster":
        if cluster is None:
            raise ValueError("estimator.type: 'cluster' needs the cluster (pass cluster=)")
        if e.formation_prior and formation is None:
            raise ValueError("estimator.formation_prior: needs the formation the robots were "
                             "placed in (pass formation=)")
        if s.odometry is not None:
            kw["odometry_sigma_v"] = s.odometry.speed_sigma
            kw["odometry_sigma_omega"] = math.radians(s.odometry.turn_sigma_deg)
        placed = sc.initial
        if e.formation_prior and (placed.placement_sigma_m > 0 or placed.placement_sigma_deg > 0):
            # the prior is what the placement error makes of the shape (a floor keeps it
            # proper when one of the two is exactly 0)
            kw["placement_sigma_m"] = max(placed.placement_sigma_m, 1e-6)
            kw["placement_sigma_rad"] = max(math.radians(placed.placement_sigma_deg), 1e-6)
        kw.update(e.params)  # the filter's own noise figures may differ from the sensors'
        return ClusterEstimator(cluster, **kw, position_timeout=position_timeout,
                                heading_timeout=heading_timeout,
                                formation=formation if e.formation_prior else None)
    if s.odometry is not None:
        kw["odometry_sigma_v"] = s.odometry.speed_sigma
        kw["odometry_sigma_omega"] = math.radians(s.odometry.turn_sigma_deg)
    kw.update(e.params)
    # the fused estimator's position is bounded by its covariance, not by the fixes' age
    kw["position_timeout"] = e.position_timeout_s
    kw["heading_timeout"] = heading_timeout
    if e.max_position_sigma_m is not None:
        kw["max_position_sigma"] = e.max_position_sigma_m
    return FusedEstimator(n, **kw)


def make_controller(sc: Scenario, cl: Any, robot: Any, base: Any = None) -> Any:
    """The scenario's cluster-space controller (gains in 1/s; limits converted to SI).

    ``base``: the scenario's own cluster when ``cl`` is the cluster over some of its robots
    (a membership change); the gains and rate limits, named for ``base``, are mapped to
    ``cl``'s variables (:func:`clusterspace.control.membership.subset_gains`).
    """
    from clusterspace.control import ClusterController, CommandLimits, Gains
    from clusterspace.models import uncontrollable_variables

    c = sc.controller
    lim = c.limits
    # gains by kind ("shape = 0.3") are named for the scenario's own cluster
    named = base if base is not None else cl
    kp, kd, ki = (expand_kind_gains(named, g) for g in (c.kp, c.kd, c.ki))
    cluster_rates, i_limit = lim.cluster, c.i_limit
    if base is not None:
        from clusterspace.control.membership import subset_gains

        kp, kd, ki, cluster_rates = (subset_gains(base, cl, g) for g in (kp, kd, ki,
                                                                        cluster_rates))
        if isinstance(i_limit, dict):
            i_limit = subset_gains(base, cl, i_limit)
    rates = {}
    for k, v in cluster_rates.items():
        rates[k] = math.radians(v) if _var(cl, k).is_angle else float(v)
    return ClusterController(
        cl,
        gains=Gains(kp=dict(kp), kd=dict(kd), ki=dict(ki), i_limit=i_limit,
                    d_filter_s=c.d_filter_s),
        feedforward=c.feedforward,
        limits=CommandLimits(
            robot_speed=lim.robot_speed,
            robot_turn_rate=None if lim.robot_turn_rate is None
            else math.radians(lim.robot_turn_rate),
            cluster_rate=rates,
        ),
        condition_limit=c.condition_limit,
        inverse=c.inverse,
        jacobian_every=c.jacobian_every,
        uncontrolled=uncontrollable_variables(cl, robot),
    )


class RobotPath:
    """A desired motion given in robot space, re-expressed in a cluster's variables.

    Every robot moves on straight lines between its poses at the key times (the heading by the
    shorter turn), at constant velocity on each segment; before the first key time the first
    poses are held, after the last the last. ``motion(t)`` returns ``C_des = KIN(R_des)`` and
    ``dC_des = J(R_des) dR_des``, or NaN feed-forward (no feed-forward: the law alone) where
    J is undefined; :meth:`robots` gives ``(R_des, dR_des)``. The same path on two
    parameterizations asks both for the same robot motion.

    Parameters
    ----------
    cluster : Cluster
        Planar cluster (``m = 3``), minimal or redundant.
    times : array_like (K,)
        Increasing key times, s.
    poses : array_like (K, n, 3)
        Robot poses ``(x, y, yaw)`` at the key times, ENU, radians.

    Examples
    --------
    >>> import clusterspace as cs
    >>> path = RobotPath(cs.cluster("line2"), [0.0, 10.0],
    ...                  [[[0, 0, 0], [4, 0, 0]], [[0, 0, 0], [10, 0, 0]]])
    >>> C, dC = path(5.0)
    >>> float(C[cs.cluster("line2").index("d")]), float(dC[5])
    (7.0, 0.6)
    """

    def __init__(self, cluster: Any, times: Any, poses: Any) -> None:
        t = np.asarray(times, dtype=float)
        P = np.asarray(poses, dtype=float)
        if t.ndim != 1 or len(t) < 2 or not (np.diff(t) > 0).all():
            raise ValueError("times: expected at least two increasing key times")
        if P.shape != (len(t), cluster.n, 3):
            raise ValueError(f"poses: expected shape ({len(t)}, {cluster.n}, 3), got {P.shape}")
        P = P.reshape(len(t), -1).copy()
        # headings unwrapped key to key: each segment turns the shorter way
        for k in range(1, len(t)):
            P[k, 2::3] = P[k - 1, 2::3] + np.asarray(wrap_angle(P[k, 2::3] - P[k - 1, 2::3]))
        self.cluster = cluster
        self.times = t
        self.poses = P
        self._rates = np.diff(P, axis=0) / np.diff(t)[:, None]

    def robots(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(R_des, dR_des)`` at time ``t``, ENU (yaw wrapped)."""
        times = self.times
        if t <= times[0] or t >= times[-1]:
            R = self.poses[0 if t <= times[0] else -1].copy()
            dR = np.zeros(R.size)
        else:
            k = int(np.searchsorted(times, t, side="right")) - 1
            dR = self._rates[k].copy()
            R = self.poses[k] + dR * (t - times[k])
        R[2::3] = wrap_angle(R[2::3])
        return R, dR

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        from clusterspace.base import SingularConfigurationError

        R, dR = self.robots(t)
        C = self.cluster.forward(R)
        try:
            dC = self.cluster.cluster_velocity(R, dR)
        except SingularConfigurationError:
            dC = np.full(self.cluster.cluster_size, np.nan)  # J undefined: no feed-forward
        return C, dC


def make_robot_path(sc: Scenario, cl: Any) -> RobotPath:
    """The :class:`RobotPath` of a ``desired.type = "robot_path"`` section (ENU, radians)."""
    d = sc.desired
    assert isinstance(d, RobotPathConfig)
    conv = sc.heading_convention
    poses = [[[x, y, heading_to_yaw(h, conv)] for x, y, h in key] for key in d.poses]
    return RobotPath(cl, d.times, poses)


def make_desired(sc: Scenario, cl: Any, C0: np.ndarray) -> Any:
    """The scenario's desired motion ``motion(t) -> (C_des, dC_des)``, ENU.

    Variables a regulation scenario does not name keep their initial value ``C0``.
    """
    from clusterspace.control import CircleTrajectory, Regulation, TimeTable, WaypointTrajectory

    conv = sc.heading_convention
    d = sc.desired
    if isinstance(d, HelixConfig | TumbleConfig | MovesConfig):
        return make_desired_3d(sc, cl, C0)
    if isinstance(d, RobotPathConfig):
        return make_robot_path(sc, cl)
    if isinstance(d, RegulationConfig):
        base = _vector(cl, {**formation_values(cl, d.formation, conv),
                            **cluster_values(cl, d.values, conv)}, C0)
        steps = [(s.t, {**formation_values(cl, s.formation, conv),
                        **cluster_values(cl, s.values, conv)}) for s in d.steps]
        return Regulation(cl, base, steps)
    if isinstance(d, CircleConfig):
        heading = cluster_values(cl, {"thc": d.heading}, conv)["thc"]
        rate = cluster_rates(cl, {"thc": d.rotation_rate}, conv)["thc"]
        return CircleTrajectory(
            cl,
            center=(d.center[0], d.center[1]),
            diameter=d.diameter,
            speed=d.speed,
            rotation_rate=rate,
            thc0=heading,
            phase0=math.radians(d.start_angle),
            direction=1 if d.direction == "ccw" else -1,
            fixed=cluster_values(cl, d.shape, conv),
        )
    if isinstance(d, WaypointsConfig):
        fixed = {k: float(C0[cl.index(k)]) for k in cl.cluster_vars}
        fixed.update(cluster_values(cl, d.fixed, conv))
        return WaypointTrajectory.through(
            cl, [tuple(p) for p in d.points], d.speed, start_time=d.start_time, fixed=fixed
        )
    if isinstance(d, FieldSeekConfig):
        return make_navigator(sc, cl, C0, cluster_values(cl, d.values, conv))
    assert isinstance(d, TimeTableConfig)
    defaults = {k: float(C0[cl.index(k)]) for k in cl.cluster_vars}
    return TimeTable.from_csv(
        cl, d.csv, interpolation=d.interpolation, defaults=defaults, convention=conv
    )


def build_session(scenario: Scenario | str | Path, plant: Plant) -> Session:
    """The :class:`~clusterspace.loop.Session` a scenario describes, driving ``plant``.

    Parameters
    ----------
    scenario : Scenario or str or Path
        Validated scenario or a name/path for :func:`load_scenario`.
    plant : Plant
        What to drive: the simulator's plant (:func:`clusterspace.sim.build_plant`; or use
        :func:`clusterspace.sim.build_session`, which builds it), or real robots. It must
        take the robot model's commands (``robot.command_names``).

    Returns
    -------
    Session
        The loop, with ``session.scenario`` set to the validated scenario.
    """
    from clusterspace.loop import Session

    sc = as_scenario(scenario)
    cl = make_cluster(sc)
    robot = make_robot(sc, cl.n)
    C0 = cl.forward(initial_poses(sc, cl))
    adapter, command_names = robot.command, robot.command_names
    if sc.controller.law in FORCE_LAWS:  # forces F_r, allocated to the actuators
        controller = make_force_controller(sc, cl, C0)
        adapter = controller.actuator_commands
        command_names = controller.model.model.actuation.names
        takes = tuple(getattr(plant, "command_names", ()))
        if takes != tuple(command_names):  # never send forces as velocities
            raise ValueError(
                f"controller.law: {sc.controller.law!r} sends actuator forces "
                f"{command_names}; this plant takes {takes or 'unnamed commands'} (the force "
                "laws drive the simulator's rigid-body plant only)")
    else:
        controller = supervise(sc, cl, robot, make_controller(sc, cl, robot))
    desired = make_desired(sc, cl, C0)
    formation = C0 if sc.estimator.formation_prior else None  # where the robots were placed
    session = Session(
        cl,
        controller,
        make_estimator(sc, cl.n, cl, formation),
        plant,
        desired,
        servo_rate_hz=sc.servo_rate_hz,
        adapter=adapter,
        command_names=command_names,
    )
    session.scenario = sc
    if hasattr(controller, "clock"):
        controller.clock = lambda: session.t  # template switches follow the loop's time
    if sc.membership is not None:
        make_membership(sc, session, robot)
    return session


def make_membership(sc: Scenario, session: Session, robot: Any) -> Any:
    """The scenario's :class:`~clusterspace.loop.membership.Membership`, attached to
    ``session``: its loss detector, scheduled events, and a controller for any subset of the
    robots built from the scenario's gains (robots 1-based in the file, 0-based here)."""
    from clusterspace.control.membership import LossDetector
    from clusterspace.loop.membership import Membership

    m = sc.membership
    assert m is not None
    base = session.cluster

    def controller_for(cl: Any, members: tuple[int, ...]) -> Any:
        return supervise(sc, cl, robot, make_controller(sc, cl, robot, base=base))

    detector = LossDetector(
        base.n, session.dt, silent_after=m.silent_after_s, stuck_window=m.stuck_window_s,
        stuck_min_commanded=m.stuck_min_commanded_m, stuck_ratio=m.stuck_ratio)
    return Membership(
        session, controller_for=controller_for,
        members=None if m.members is None else [r - 1 for r in m.members],
        detector=detector,
        schedule=[(e.t, e.robot - 1, e.action) for e in m.events])


# ----------------------------------------------------------------------------- builders
def make_obstacles(sc: Any) -> list:
    """The scenario's obstacles as control-layer objects."""
    from clusterspace.control.avoidance import Circle, Polygon

    out = []
    for ob in sc.obstacles:
        if ob.type == "circle":
            out.append(Circle((ob.center[0], ob.center[1]), ob.radius))
        else:
            out.append(Polygon(tuple((float(x), float(y)) for x, y in ob.vertices)))
    return out


def _field(sc: Any) -> Any:
    from clusterspace.control.avoidance import RepulsiveField

    a = sc.avoidance or AvoidanceConfig()
    return RepulsiveField(make_obstacles(sc), robot_radius=a.robot_radius,
                          influence=a.influence, gain=a.gain, min_distance=a.min_distance,
                          pair_influence=a.pair_influence, max_push=a.max_push,
                          shape_penalty=a.shape_penalty, margin=a.margin)


def _with_terms(ctrl: Any, *terms: Any) -> Any:
    """The same controller with more extra terms (a controller's configuration is fixed)."""
    from clusterspace.control import ClusterController

    gained = set(ctrl.gains.controlled(ctrl.cluster))  # once: O(n) a call for many robots
    forced = [v for v, on in zip(ctrl.cluster.cluster_vars, ctrl.controlled, strict=True)
              if not on and v in gained]
    return ClusterController(
        ctrl.cluster, ctrl.gains, feedforward=ctrl.feedforward, limits=ctrl.limits,
        condition_limit=ctrl.condition_limit, inverse=ctrl.inverse,
        jacobian_every=ctrl.jacobian_every,
        extra_terms=(*ctrl.cluster_terms, *ctrl.robot_terms, *terms), uncontrolled=forced)


def supervise(sc: Any, cl: Any, robot: Any, controller: Any) -> Any:
    """The controller a scenario with obstacles, avoidance or templates runs.

    Returns ``controller`` unchanged for a scenario without those sections; otherwise a
    :class:`~clusterspace.control.templates.TemplateSwitcher` whose first phase is
    ``controller`` (with the avoidance term added) and whose other phases are the switches.
    """
    if not (sc.obstacles or sc.avoidance is not None or sc.templates is not None
            or sc.shape_policy is not None):
        return controller
    from dataclasses import replace as _replace

    from clusterspace.control import ClusterController, Gains
    from clusterspace.control.avoidance import SafetyFilter
    from clusterspace.control.templates import (
        Phase,
        SmoothMoves,
        TemplateSwitcher,
    )
    from clusterspace.kinematics import cluster as template_cluster
    from clusterspace.models import uncontrollable_variables

    avoid = sc.avoidance is not None or bool(sc.obstacles)
    field = _field(sc) if avoid else None

    def with_terms(ctrl: Any) -> Any:
        return ctrl if field is None else _with_terms(ctrl, field.cluster_term(ctrl.cluster))

    phases = [Phase("start", with_terms(controller))]
    schedule = []
    t_cfg = sc.templates
    conv = sc.heading_convention
    for s in (t_cfg.switch if t_cfg is not None else ()):
        tcl = template_cluster(s.cluster)
        ctrl = ClusterController(
            tcl, Gains(kp=dict(s.kp)), feedforward=True,
            limits=_replace(controller.limits, cluster_rate={}),
            condition_limit=controller.condition_limit, inverse=s.inverse,
            jacobian_every=controller.jacobian_every,
            uncontrolled=uncontrollable_variables(tcl, robot),
        )
        legs = [(leg.duration, cluster_values(tcl, leg.values, conv)) for leg in s.legs]

        def make(start, t0, _cl=tcl, _legs=legs):
            return SmoothMoves(_cl, start, _legs, t0)

        phases.append(Phase(s.name, with_terms(ctrl), make if legs else None))
        schedule.append((s.at, s.name))
    rule = None
    eq = t_cfg.equivalent_geometry if t_cfg is not None else None
    if eq is not None:
        from clusterspace.control.singularity import equivalent_line_geometry
        from clusterspace.control.templates import equivalent_geometry_rule

        if cl.name != "triangle3":
            raise ValueError("templates.equivalent_geometry: needs the triangle3 cluster")
        ecl = equivalent_line_geometry(cl, eq.middle)
        first = phases[0].controller
        # the same gains on the same variable names, in the relabelled template
        ectrl = ClusterController(
            ecl, first.gains, feedforward=first.feedforward, limits=first.limits,
            condition_limit=first.condition_limit, inverse=first.inverse.name,
            jacobian_every=first.jacobian_every,
            uncontrolled=uncontrollable_variables(ecl, robot))
        phases.append(Phase("equivalent", with_terms(ectrl), None))
        rule = equivalent_geometry_rule(cl, "start", "equivalent", eq.enter, eq.leave)
    policy = None
    if sc.shape_policy is not None:
        from clusterspace.control.singularity import ShapePolicy

        limits = {}
        for k, (lo, hi) in sc.shape_policy.limits.items():
            a, b = cluster_values(cl, {k: lo}, conv)[k], cluster_values(cl, {k: hi}, conv)[k]
            limits[k] = (min(a, b), max(a, b))
        policy = ShapePolicy(limits=limits, barrier_gain=sc.shape_policy.barrier_gain)
        barrier = policy.barrier_term(cl)
        for p in phases:
            if p.cluster is cl:
                p.controller = _with_terms(p.controller, barrier)
    safety = None
    if avoid and (sc.avoidance is None or sc.avoidance.safety_filter):
        a = sc.avoidance or AvoidanceConfig()
        # differential-drive robots: the constraints hold on the look-ahead points their
        # commands drive, widened so that the centres (L behind) keep the asked distances
        L = getattr(robot, "lookahead", 0.0) if sc.robots.model == "differential_drive" else 0.0
        safety = SafetyFilter(field.obstacles, min_distance=a.min_distance + 2.0 * L,
                              robot_radius=a.robot_radius, margin=a.margin + L, gamma=a.gamma,
                              buffer=a.buffer, passes=a.passes,
                              points=robot.lookahead_points if L > 0 else None)
    accel = t_cfg.accel_limit if t_cfg is not None else None
    ang = t_cfg.angular_accel_limit if t_cfg is not None else None
    return TemplateSwitcher(
        cl, phases, schedule=schedule, rule=rule,
        blend_time=t_cfg.blend_time if t_cfg else 0.0,
        accel_limit=accel, angular_accel_limit=None if ang is None else math.radians(ang),
        safety=safety, policy=policy,
    )


# ------------------------------------------------------------------------------ 3-D parts
_SPATIAL_MODELS = tuple(ATTITUDE_MODELS)
#: What the fused 3-D estimator is told of a sensor the scenario makes exact (sigma 0).
_EXACT_SIGMA_M, _EXACT_SIGMA_DEG = 0.001, 0.01


def _spatial_poses(sc: Scenario) -> np.ndarray:
    """The initial robot vector from ``[x, y, z, yaw]`` or ``[x, y, z, roll, pitch, yaw]``
    poses in degrees (ENU)."""
    R: list[float] = []
    for pose in sc.initial.poses or ():
        R += [float(v) for v in pose[:3]]
        R += [float(wrap_angle(math.radians(a))) for a in pose[3:]]
    return np.array(R)


def _given(cfg: Any, mapping: dict[str, tuple[str, Any]]) -> dict[str, Any]:
    """Keyword arguments for the fields of ``cfg`` the file gives, converted."""
    return {kw: conv(getattr(cfg, f)) for f, (kw, conv) in mapping.items()
            if f in cfg.model_fields_set and getattr(cfg, f) is not None}


def make_robot_3d(sc: Scenario, n: int) -> Any:
    """The scenario's 3-D robot model (:mod:`clusterspace.models.robots3d`) for ``n``
    robots: the fields ``[robots]`` gives, the model's own defaults for the rest; its
    integration step is ``robots.internal_step``."""
    from clusterspace.models import BlimpRobot, MultirotorRobot, RigidBodyRobot

    r = sc.robots
    same = (lambda v: float(v))  # noqa: E731
    rad = math.radians
    common = {"velocity_time_constant": ("tau", same), "max_speed": ("max_speed", same),
              "max_accel": ("max_accel", same)}
    if r.model == "rigid_body":
        kw = _given(r, {**common, "max_turn_rate": ("max_angular_rate", rad),
                        "max_angular_accel": ("max_angular_accel", rad)})
        return RigidBodyRobot(n, max_step=r.internal_step, **kw)
    four = {**common, "max_climb_rate": ("max_climb_rate", same),
            "max_descent_rate": ("max_descent_rate", same),
            "max_turn_rate": ("max_yaw_rate", rad), "max_angular_accel": ("max_yaw_accel", rad)}
    if r.model == "blimp":
        kw = _given(r, {**four, "look_ahead": ("lookahead", same)})
        return BlimpRobot(n, max_step=r.internal_step, **kw)
    return MultirotorRobot(n, max_step=r.internal_step, **_given(r, four))


def make_sensors_3d(sc: Scenario) -> list[Any]:
    """The 3-D sensor models: GPS with its vertical error, barometer, AHRS, in that order."""
    from clusterspace.models import GPS3D, AttitudeSensor, Barometer

    s = sc.sensors
    out: list[Any] = []
    if s.gps is not None:
        g = s.gps
        out.append(GPS3D(g.rate_hz, g.cep_m, g.latency_s, g.dropout, hdop=g.hdop, vdop=g.vdop,
                         stagger=not g.synchronized, outages=[tuple(w) for w in g.outages],
                         correlated_sigma_m=g.correlated_sigma_m,
                         correlation_time_s=g.correlation_time_s))
    if s.barometer is not None:
        b = s.barometer
        out.append(Barometer(b.rate_hz, b.sigma_m, b.latency_s, b.dropout, bias_m=b.bias_m,
                             bias_sigma_m=b.bias_sigma_m,
                             drift_m_per_sqrt_s=b.drift_m_per_sqrt_s,
                             stagger=not b.synchronized))
    if s.attitude is not None:
        a = s.attitude
        out.append(AttitudeSensor(a.rate_hz, math.radians(a.sigma_roll_pitch_deg),
                                  math.radians(a.sigma_yaw_deg), a.latency_s, a.dropout,
                                  yaw_bias_rad=math.radians(a.yaw_bias_deg),
                                  stagger=not a.synchronized))
    return out


def make_estimator_3d(sc: Scenario, n: int) -> Any:
    """The 3-D estimator (:mod:`clusterspace.models.estimator3d`): ``raw`` passes the latest
    fix and attitude through; ``fused`` filters them, told the scenario's sensor noise (where
    it is not zero: a filter needs a positive variance) and the robot model, whose limits
    bound the commands it predicts with (an exact sensor, sigma 0, is told as 1 mm or
    0.01 deg). ``estimator.params`` of the planar filter
    (``q_xy``, ``q_yaw``, ...) go to its horizontal filter."""
    from clusterspace.models import GPS3D, FusedEstimator3D, RawEstimator3D, cep_to_sigma

    e = sc.estimator
    dof = ATTITUDE_MODELS[sc.robots.model]
    heading_timeout = e.heading_timeout_s if e.heading_timeout_s is not None else e.timeout_s
    position_timeout = e.position_timeout_s if e.position_timeout_s is not None else e.timeout_s
    if e.type == "raw":
        return RawEstimator3D(n, dof=dof, position_timeout=position_timeout,
                              heading_timeout=heading_timeout)
    s = sc.sensors
    kw: dict[str, Any] = {}
    # An exact sensor is told as the floor (a filter needs a positive variance), so a
    # noise-free scenario's filter follows its sensors instead of its predictions.
    m_floor, deg_floor = _EXACT_SIGMA_M, math.radians(_EXACT_SIGMA_DEG)
    if s.gps is not None:
        cep = s.gps.cep_m
        kw["gps_sigma"] = max(cep_to_sigma(cep), m_floor)
        kw["gps_vertical_sigma"] = max(GPS3D(cep_m=cep, hdop=s.gps.hdop,
                                             vdop=s.gps.vdop).vertical_sigma_m, m_floor)
    if s.barometer is not None:
        kw["barometer_sigma"] = max(s.barometer.sigma_m, m_floor)
    if s.attitude is not None:
        kw["attitude_sigma_roll_pitch"] = max(math.radians(s.attitude.sigma_roll_pitch_deg),
                                              deg_floor)
        kw["attitude_sigma_yaw"] = max(math.radians(s.attitude.sigma_yaw_deg), deg_floor)
    if e.max_position_sigma_m is not None:
        kw["max_position_sigma"] = e.max_position_sigma_m
    import inspect

    own = set(inspect.signature(FusedEstimator3D).parameters)
    kw.update({k: v for k, v in e.params.items() if k in own})
    horizontal = {k: v for k, v in e.params.items() if k not in own}  # q_xy, q_yaw, ...
    return FusedEstimator3D(n, dof=dof, heading_timeout=heading_timeout,
                            horizontal_options=horizontal,
                            position_timeout=e.position_timeout_s,
                            robot=make_robot_3d(sc, n), **kw)


def make_desired_3d(sc: Scenario, cl: Any, C0: np.ndarray) -> Any:
    """The 3-D desired motions (``helix``, ``tumble``) and smooth ``moves`` (any cluster),
    ENU; variables a motion does not set hold their initial value ``C0`` (``moves``) or
    their ``shape`` value (default 0)."""
    from clusterspace.control import AttitudeBump, HelixTrajectory, TumbleTrajectory
    from clusterspace.control.templates import SmoothMoves

    conv = sc.heading_convention
    d = sc.desired
    if isinstance(d, MovesConfig):
        legs = [(leg.duration, cluster_values(cl, leg.values, conv)) for leg in d.legs]
        return SmoothMoves(cl, np.array(C0, dtype=float), legs, d.start_time)
    fixed = cluster_values(cl, d.shape, conv)
    if isinstance(d, HelixConfig):
        bumps = []
        for t in d.tilts:
            amp = t.amplitude
            if _var(cl, t.variable).is_angle:
                amp = math.radians(amp)
            bumps.append(AttitudeBump(t.variable, amp, start=t.start, rise=t.rise,
                                      hold=t.hold))
        z0 = float(C0[cl.index("zc")]) if d.altitude is None else d.altitude
        return HelixTrajectory(
            cl, center=(d.center[0], d.center[1]), diameter=d.diameter, speed=d.speed,
            climb_rate=d.climb_rate, z0=z0, yaw0=math.radians(d.heading),
            rotation_rate=math.radians(d.rotation_rate), phase0=math.radians(d.start_angle),
            direction=1 if d.direction == "ccw" else -1, fixed=fixed, bumps=bumps)
    assert isinstance(d, TumbleConfig)
    center = tuple(float(v) for v in (C0[:3] if d.center is None else d.center))
    return TumbleTrajectory(
        cl, center=center, yaw0=math.radians(d.heading), pitch0=math.radians(d.pitch),
        roll0=math.radians(d.roll), yaw_rate=math.radians(d.yaw_rate),
        roll_rate=math.radians(d.roll_rate), pitch_amplitude=math.radians(d.pitch_amplitude),
        pitch_period=d.pitch_period, fixed=fixed)
# ------------------------------------------------------------ robot dynamics, force laws
def make_body(sc: Scenario, *, model_of_controller: bool = False) -> Any:
    """The robots' dynamic model (:class:`~clusterspace.models.dynamics.PlanarBody` or
    :class:`~clusterspace.models.dynamics.FourDOFBody`) a
    scenario's ``[dynamics]`` and ``[environment]`` describe, with the mean current and wind.

    With ``model_of_controller`` it is the force laws' model instead: scaled by
    ``controller.dynamic.mismatch`` and, for ``environment = "calm"``, without current and
    wind.
    """
    from clusterspace.models.dynamics import (
        Environment,
        PlanarBody,
        bluerov2_heavy,
        generalized_actuation,
        indoor_blimp,
        otter_usv,
    )

    d = sc.dynamics
    if d is None:
        raise ValueError("dynamics: the scenario has no [dynamics] section")
    e = sc.environment
    env = Environment() if e is None else Environment(list(e.current), list(e.wind))
    if d.preset == "bluerov2":  # 4-DOF presets: no overrides (DynamicsConfig.problems)
        body = bluerov2_heavy(environment=env)
    elif d.preset == "blimp":
        body = indoor_blimp(environment=env)
    elif d.preset == "otter":
        body = otter_usv(payload=25.0 if d.payload is None else d.payload,
                         fully_actuated=True, environment=env)
    elif d.preset == "amigobot":
        m = 3.6  # models.dynamics.amigobot's figures, on omni wheels
        body = PlanarBody(name="AmigoBot (omni)", mass=m, inertia=m * (0.33**2 + 0.28**2) / 12,
                          added_mass=np.zeros(3), linear_damping=np.array([4.0, 4.0, 0.1]),
                          quadratic_damping=np.zeros(3),
                          actuation=generalized_actuation(4.0, 4.0, 0.56), environment=env)
    else:
        body = PlanarBody(
            name=d.kind or "rover", mass=float(d.mass), inertia=float(d.inertia),  # type: ignore[arg-type]
            added_mass=np.asarray(d.added_mass or (0.0, 0.0, 0.0), dtype=float),
            linear_damping=np.asarray(d.linear_damping, dtype=float),
            quadratic_damping=np.asarray(d.quadratic_damping or (0.0, 0.0, 0.0), dtype=float),
            actuation=generalized_actuation(*d.force_max),  # type: ignore[misc]
            environment=env,
            wind_area=np.asarray(d.wind_area or (0.0, 0.0, 0.0), dtype=float))
    changes: dict[str, Any] = {}
    for k in ("mass", "inertia", "added_mass", "linear_damping", "quadratic_damping",
              "wind_area"):
        v = getattr(d, k)
        if v is not None and d.preset is not None:
            changes[k] = float(v) if np.isscalar(v) else np.asarray(v, dtype=float)
    if d.force_max is not None and d.preset is not None:
        changes["actuation"] = generalized_actuation(*d.force_max)
    if changes:
        body = body.with_(**changes)
    if model_of_controller:
        mm = sc.controller.dynamic.mismatch
        if mm.environment == "calm":
            body = body.with_(current=np.zeros(2), wind=np.zeros(2))
        body = body.with_(mass_scale=mm.mass, drag_scale=mm.drag)
    return body


def make_force_controller(sc: Scenario, cl: Any, C0: np.ndarray) -> Any:
    """The scenario's force-level controller
    (:class:`~clusterspace.control.dynamic_control.ForceLawController`) with its own model of
    the robots (:func:`make_body` with ``model_of_controller``)."""
    from clusterspace.control.dynamic_control import ForceLawController
    from clusterspace.models.dynamics import ClusterDynamics

    c = sc.controller
    f = c.dynamic
    w = np.full(cl.size, f.bandwidth)
    for k, v in f.bandwidths.items():
        w[cl.index(k)] = v
    model = ClusterDynamics(cl, make_body(sc, model_of_controller=True))
    return ForceLawController(model, c.law, C0, bandwidth=w, integral=f.integral,
                              observer_bandwidth=f.observer_bandwidth,
                              condition_limit=c.condition_limit)
