"""Scenario sections for the paper's Sec. VIII: ``obstacles``, ``avoidance``, ``templates``.

All three are optional; a scenario without them runs exactly as before. Units as in the rest
of a scenario file: SI, angles in degrees in the file's ``heading_convention``.

.. code-block:: toml

    [[obstacles]]                      # circles and polygons, world frame (ENU), m
    type = "polygon"
    vertices = [[10, 1], [20, 1], [20, 5], [10, 5]]
    [[obstacles]]
    type = "circle"
    center = [4, -3]
    radius = 0.6

    [avoidance]                        # repulsive fields + the safety filter
    robot_radius = 0.25                # footprint, m
    min_distance = 1.5                 # robot-robot centre distance that holds, m
    influence = 1.0                    # obstacle clearance where the field starts, m
    pair_influence = 2.5               # robot-robot distance where robots start to repel, m
    gain = 0.02
    shape_penalty = 20.0               # how hard the cluster tries to keep its shape
    gamma = 1.0                        # barrier rate of the safety filter, 1/s
    buffer = 0.1                       # extra distance the filter keeps (lag, noise), m

    [templates]                        # template switching with bumpless transfer
    blend_time = 2.0                   # command cross-fade, s
    accel_limit = 1.0                  # m/s^2 on every robot's commanded velocity
    [[templates.switch]]
    at = 16.0                          # s
    name = "line"
    cluster = "line3"                  # a built-in, "line3", or "triangle3[213]" (relabelled)
    kp = { xc = 0.5, yc = 0.5, thc = 0.5, L = 0.5, a = 0.5, b = 0.5 }
    legs = [ { duration = 10, values = { thc = 0, b = 0, L = 6 } },
             { duration = 55, values = { xc = 27 } } ]

The first phase is the scenario's own cluster, controller and desired motion. Each switch
starts a phase on its template whose desired motion starts from the previous desired pose
re-expressed in the new template (:class:`~clusterspace.control.templates.TemplateSwitcher`)
and moves through the ``legs`` (quintic legs; unnamed variables hold). A switch without
``legs`` re-expresses the scenario's desired motion into the new template instead.

:func:`supervise` builds the controller the session runs; :func:`safety_metrics` scores a run.
"""

from __future__ import annotations

import itertools
import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from clusterspace.control.avoidance import RepulsiveField, SafetyFilter
from clusterspace.sim.plots import plot_overhead  # re-exported: the figure lives in sim.plots

__all__ = [
    "AvoidanceConfig",
    "CircleObstacle",
    "EquivalentGeometryConfig",
    "PolygonObstacle",
    "ShapePolicyConfig",
    "SwitchConfig",
    "TemplatesConfig",
    "make_obstacles",
    "plot_overhead",
    "safety_metrics",
    "supervise",
]

PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


_FIELD = RepulsiveField()
_FILTER = SafetyFilter()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CircleObstacle(_Strict):
    type: Literal["circle"]
    center: tuple[Finite, Finite]
    radius: PosFloat


class PolygonObstacle(_Strict):
    type: Literal["polygon"]
    vertices: list[tuple[Finite, Finite]] = Field(min_length=3)


ObstacleConfig = Annotated[CircleObstacle | PolygonObstacle, Field(discriminator="type")]


class AvoidanceConfig(_Strict):
    # Defaults are the API's (RepulsiveField, SafetyFilter): one place for each.
    robot_radius: NonNegFloat = _FIELD.robot_radius
    min_distance: PosFloat = _FIELD.min_distance
    influence: PosFloat = _FIELD.influence
    pair_influence: PosFloat = _FIELD.pair_influence
    gain: NonNegFloat = _FIELD.gain
    max_push: PosFloat = _FIELD.max_push
    shape_penalty: NonNegFloat = _FIELD.shape_penalty
    margin: NonNegFloat = _FIELD.margin
    """Clearance kept between a robot's footprint and an obstacle, m."""
    gamma: PosFloat = _FILTER.gamma
    buffer: NonNegFloat = _FILTER.buffer
    """Distance the safety filter keeps on top of min_distance and margin, m (lag, noise)."""
    safety_filter: bool = True

    @model_validator(mode="after")
    def _ranges(self) -> AvoidanceConfig:
        if self.pair_influence <= self.min_distance:
            raise ValueError("pair_influence: must be larger than min_distance")
        if self.influence <= self.margin:
            raise ValueError("influence: must be larger than margin")
        return self


class LegConfig(_Strict):
    duration: PosFloat
    values: dict[str, Finite]


class SwitchConfig(_Strict):
    at: NonNegFloat
    """Time of the switch, s."""
    name: str
    cluster: str
    kp: dict[str, NonNegFloat] = Field(min_length=1)
    legs: list[LegConfig] = Field(default_factory=list)
    inverse: Literal["exact", "dls"] = "dls"


class EquivalentGeometryConfig(_Strict):
    """Relabel the robots while the desired shape is near the line with ``middle`` in the
    middle (paper Sec. VIII-B): a phase on ``triangle3[...]`` (an end robot as robot 1) that
    runs the scenario's desired motion re-expressed, entered above ``enter`` and left below
    ``leave`` (condition number of J^-1 at the desired pose)."""

    middle: Literal[1, 2, 3] = 1
    enter: PosFloat = 200.0
    leave: PosFloat = 50.0

    @model_validator(mode="after")
    def _hysteresis(self) -> EquivalentGeometryConfig:
        if not self.enter > self.leave > 1:
            raise ValueError("expected enter > leave > 1")
        return self


class ShapePolicyConfig(_Strict):
    """Limits on cluster variables (m, or degrees in the file's convention) applied to the
    desired motion, and a barrier pushing the estimate back inside a crossed limit."""

    limits: dict[str, tuple[Finite, Finite]] = Field(default_factory=dict)
    barrier_gain: NonNegFloat = 0.5


class TemplatesConfig(_Strict):
    blend_time: NonNegFloat = 2.0
    accel_limit: PosFloat | None = 1.0
    angular_accel_limit: PosFloat | None = None
    """deg/s^2 on every robot's commanded turn rate."""
    switch: list[SwitchConfig] = Field(default_factory=list)
    equivalent_geometry: EquivalentGeometryConfig | None = None

    @model_validator(mode="after")
    def _check(self) -> TemplatesConfig:
        from clusterspace.kinematics import cluster as template_cluster

        times = [s.at for s in self.switch]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError("switch: times must increase")
        problems = []
        for i, s in enumerate(self.switch):
            try:
                cl = template_cluster(s.cluster)
            except ValueError as exc:
                problems.append(f"switch.{i}.cluster: {exc}")
                continue
            names = set(cl.cluster_vars)
            for k in s.kp:
                if k not in names:
                    problems.append(f"switch.{i}.kp.{k}: unknown cluster variable of {s.cluster}")
            for j, leg in enumerate(s.legs):
                for k in leg.values:
                    if k not in names:
                        problems.append(f"switch.{i}.legs.{j}.values.{k}: unknown cluster "
                                        f"variable of {s.cluster}")
        if problems:
            raise ValueError("; ".join(problems))
        return self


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

    forced = [v for v, on in zip(ctrl.cluster.cluster_vars, ctrl.controlled, strict=True)
              if not on and v in ctrl.gains.controlled(ctrl.cluster)]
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
    from clusterspace.sim.build import cluster_values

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
        safety = SafetyFilter(field.obstacles, min_distance=a.min_distance,
                              robot_radius=a.robot_radius, margin=a.margin, gamma=a.gamma,
                              buffer=a.buffer)
    accel = t_cfg.accel_limit if t_cfg is not None else None
    ang = t_cfg.angular_accel_limit if t_cfg is not None else None
    return TemplateSwitcher(
        cl, phases, schedule=schedule, rule=rule,
        blend_time=t_cfg.blend_time if t_cfg else 0.0,
        accel_limit=accel, angular_accel_limit=None if ang is None else math.radians(ang),
        safety=safety, policy=policy,
    )


def safety_metrics(rec: Any, sc: Any) -> dict[str, Any]:
    """Smallest robot-robot distance and obstacle clearance over a run (true poses)."""
    from clusterspace.control.avoidance import clearances

    obstacles = make_obstacles(sc)
    radius = sc.avoidance.robot_radius if sc.avoidance is not None else 0.0
    dmin, hmin, t_d, t_h = math.inf, math.inf, None, None
    for t, R in zip(rec.t, rec.R_true, strict=True):
        if not np.isfinite(R).all():
            continue
        d, h = clearances(R, obstacles, radius)
        if d < dmin:
            dmin, t_d = d, float(t)
        if h < hmin:
            hmin, t_h = h, float(t)
    out: dict[str, Any] = {
        "min_robot_distance_m": dmin, "at_s": t_d,
        "min_distance_required_m": sc.avoidance.min_distance if sc.avoidance else None,
        "min_obstacle_clearance_m": hmin if obstacles else None,
        "clearance_at_s": t_h if obstacles else None,
        "robot_radius_m": radius,
    }
    if sc.templates is not None:
        dR = np.asarray(rec.dR_cmd, dtype=float)
        dt = 1.0 / sc.servo_rate_hz
        acc = np.zeros(len(dR))
        if len(dR) > 1:
            d = np.diff(dR, axis=0).reshape(len(dR) - 1, -1, 3)[:, :, :2]
            acc[1:] = np.hypot(d[..., 0], d[..., 1]).max(axis=1) / dt
        out["max_command_accel_mps2"] = float(acc.max()) if len(acc) else 0.0
        out["accel_limit_mps2"] = sc.templates.accel_limit
        out["switches"] = [{"t": s.at, "to": s.name} for s in sc.templates.switch]
    return out
