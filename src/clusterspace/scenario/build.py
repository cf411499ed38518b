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
from clusterspace.scenario.schema import (
    CircleConfig,
    RegulationConfig,
    Scenario,
    TimeTableConfig,
    WaypointsConfig,
    load_scenario,
)
from clusterspace.scenario.sections import AvoidanceConfig, expand_kind_gains

if TYPE_CHECKING:
    from clusterspace.loop import Plant, Session

__all__ = [
    "as_scenario",
    "build_session",
    "cluster_rates",
    "cluster_values",
    "formation_values",
    "initial_poses",
    "make_cluster",
    "make_controller",
    "make_desired",
    "make_estimator",
    "make_obstacles",
    "make_robot",
    "make_sensors",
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
    C = np.zeros(cl.size) if default is None else np.array(default, dtype=float)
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


# ------------------------------------------------------------------------------- parts
def make_robot(sc: Scenario, n: int) -> Any:
    """The scenario's robot model for ``n`` robots."""
    from clusterspace.models import DifferentialDriveRobot, HolonomicRobot

    r = sc.robots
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
    """The scenario's sensor models (GPS, compass, odometry), in that order."""
    from clusterspace.models import GPS, Compass, Odometry

    s = sc.sensors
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
    return out


def make_estimator(sc: Scenario, n: int, cluster: Any = None, formation: Any = None) -> Any:
    """The scenario's estimator with its own timeouts; the fused and cluster ones are told the
    scenario's sensor noise (the fused one also its position-uncertainty bound). The cluster
    estimator needs ``cluster``, and with ``estimator.formation_prior`` the cluster vector the
    robots were placed in (the scenario's initial configuration), ``formation``."""
    from clusterspace.models import ClusterEstimator, FusedEstimator, RawEstimator, cep_to_sigma

    e = sc.estimator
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


def make_controller(sc: Scenario, cl: Any, robot: Any) -> Any:
    """The scenario's cluster-space controller (gains in 1/s; limits converted to SI)."""
    from clusterspace.control import ClusterController, CommandLimits, Gains
    from clusterspace.models import uncontrollable_variables

    c = sc.controller
    lim = c.limits
    rates = {}
    for k, v in lim.cluster.items():
        rates[k] = math.radians(v) if _var(cl, k).is_angle else float(v)
    return ClusterController(
        cl,
        gains=Gains(kp=expand_kind_gains(cl, c.kp), kd=expand_kind_gains(cl, c.kd),
                    ki=expand_kind_gains(cl, c.ki), i_limit=c.i_limit,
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


def make_desired(sc: Scenario, cl: Any, C0: np.ndarray) -> Any:
    """The scenario's desired motion ``motion(t) -> (C_des, dC_des)``, ENU.

    Variables a regulation scenario does not name keep their initial value ``C0``.
    """
    from clusterspace.control import CircleTrajectory, Regulation, TimeTable, WaypointTrajectory

    conv = sc.heading_convention
    d = sc.desired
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
        adapter=robot.command,
        command_names=robot.command_names,
    )
    session.scenario = sc
    if hasattr(controller, "clock"):
        controller.clock = lambda: session.t  # template switches follow the loop's time
    return session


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
