"""From a validated scenario to running parts: unit and convention conversion, then the
control layer's controller and desired motion, the models layer's robots, sensors, estimator
and adapter, a :class:`~clusterspace.sim.plant.SimulatedPlant` and a
:class:`~clusterspace.sim.session.Session`.

Scenario files give angles in degrees in their ``heading_convention``; everything built here is
ENU, SI, radians. A heading (``thc``, robot yaw) given as compass ``h`` becomes
``yaw = pi/2 - h``; relative orientations and signed shape angles (``phi_i``, ``beta``) change
sign; angular rates of either kind change sign.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from clusterspace.base import wrap_angle
from clusterspace.sim.scenario import (
    CircleConfig,
    RegulationConfig,
    Scenario,
    TimeTableConfig,
    WaypointsConfig,
    load_scenario,
)

__all__ = [
    "build_plant",
    "build_session",
    "cluster_rates",
    "cluster_values",
    "initial_poses",
    "make_cluster",
]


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


def initial_poses(sc: Scenario, cl: Any) -> np.ndarray:
    """The robots' initial poses ``R0`` (N,), ENU."""
    conv = sc.heading_convention
    if sc.initial.poses is not None:
        R = []
        for x, y, h in sc.initial.poses:
            R += [float(x), float(y), heading_to_yaw(h, conv)]
        return np.array(R)
    C0 = _vector(cl, cluster_values(cl, dict(sc.initial.cluster or {}), conv))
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
        out.append(GPS(s.gps.rate_hz, s.gps.cep_m, s.gps.latency_s, s.gps.dropout,
                       stagger=not s.gps.synchronized,
                       outages=[tuple(w) for w in s.gps.outages]))
    if s.compass is not None:
        out.append(
            Compass(
                s.compass.rate_hz,
                math.radians(s.compass.sigma_deg),
                s.compass.latency_s,
                s.compass.dropout,
                bias_rad=math.radians(s.compass.bias_deg),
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
                stagger=not o.synchronized,
            )
        )
    return out


def make_estimator(sc: Scenario, n: int) -> Any:
    """The scenario's estimator with its own timeouts; the fused one is told the scenario's
    sensor noise and its position-uncertainty bound."""
    from clusterspace.models import FusedEstimator, RawEstimator, cep_to_sigma

    e = sc.estimator
    heading_timeout = e.heading_timeout_s if e.heading_timeout_s is not None else e.timeout_s
    if e.type == "raw":
        position_timeout = e.position_timeout_s if e.position_timeout_s is not None else e.timeout_s
        return RawEstimator(n, position_timeout=position_timeout, heading_timeout=heading_timeout)
    s = sc.sensors
    kw: dict[str, Any] = {}
    if s.gps is not None and s.gps.cep_m > 0:
        kw["gps_sigma"] = cep_to_sigma(s.gps.cep_m)
    if s.compass is not None and s.compass.sigma_deg > 0:
        kw["compass_sigma"] = math.radians(s.compass.sigma_deg)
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
        gains=Gains(kp=dict(c.kp), kd=dict(c.kd), ki=dict(c.ki), i_limit=c.i_limit,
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
        base = _vector(cl, cluster_values(cl, d.values, conv), C0)
        steps = [(s.t, cluster_values(cl, s.values, conv)) for s in d.steps]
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


def build_plant(
    scenario: Scenario | str,
    rng: np.random.Generator | None = None,
    *,
    vectorised: bool = True,
    backend: str = "auto",
) -> Any:
    """The :class:`~clusterspace.sim.plant.SimulatedPlant` a scenario describes.

    Its random generator is ``numpy.random.default_rng(scenario.seed)`` unless given;
    ``vectorised`` and ``backend`` are passed to the plant.
    """
    from clusterspace.sim.plant import SimulatedPlant

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    cl = make_cluster(sc)
    robot = make_robot(sc, cl.n)
    R0 = initial_poses(sc, cl)
    rng = np.random.default_rng(sc.seed) if rng is None else rng
    return SimulatedPlant(
        robot, R0, make_sensors(sc), rng, internal_step=sc.robots.internal_step,
        vectorised=vectorised, backend=backend,
    )


def build_session(scenario: Scenario | str, plant: Any | None = None) -> Any:
    """The :class:`~clusterspace.sim.session.Session` a scenario describes.

    Parameters
    ----------
    scenario : Scenario or str
        Validated scenario or a name/path for :func:`load_scenario`.
    plant : Plant, optional
        What to drive (default :func:`build_plant`). A real plant must take the robot
        model's commands (``robot.command_names``).
    """
    from clusterspace.sim.session import Session

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    cl = make_cluster(sc)
    robot = make_robot(sc, cl.n)
    R0 = initial_poses(sc, cl)
    if plant is None:
        plant = build_plant(sc)
    C0 = cl.forward(R0)
    from clusterspace.sim.scenario_ext import supervise

    controller = supervise(sc, cl, robot, make_controller(sc, cl, robot))
    session = Session(
        cl,
        controller,
        make_estimator(sc, cl.n),
        plant,
        make_desired(sc, cl, C0),
        servo_rate_hz=sc.servo_rate_hz,
        adapter=robot.command,
        command_names=robot.command_names,
    )
    session.scenario = sc
    if hasattr(controller, "clock"):
        controller.clock = lambda: session.t  # template switches follow the loop's time
    return session
