"""Scenario files: one TOML file describes one closed-loop experiment.

A scenario names the cluster, the robots and their initial poses, the sensors, the estimator,
the controller (law, gains, limits), the desired motion, the duration, the scoring window and
the random seed. Files are validated with pydantic: unknown keys are refused, and every error
names the offending field (``controller.kp.dd: unknown cluster variable ...``).

Units are SI except angles, which scenario files give in **degrees** (angular rates in deg/s),
in the convention named by ``heading_convention``:

``"compass"``
    the paper's: headings clockwise from north; relative orientations and signed shape angles
    (``phi_i``, ``beta``) change sign against ENU. The paper's numbers are compass.
``"enu"``
    REP-103: headings counter-clockwise from east.

:func:`load_scenario` returns a :class:`Scenario` (the validated file, in the file's units);
:mod:`clusterspace.scenario.build` converts it to ENU radians when it builds the parts. Bundled
scenarios (``paper-fig6``, ``paper-fig7``, ``paper-fig6-tuned``, ``paper-fig7-tuned``,
``line-up``, ``narrow-passage``, ``plume-3``, ``five-lose-one``, ``swarm-100``,
``swarm-1000``, the 3-D ``blimps-2``, ``drones-3``, ``spacecraft-3``, whose sections are in
:mod:`clusterspace.scenario.sections3d`, and on rigid-body robots ``boats-2``, ``kayaks-3``,
``rovers-3-dynamic``) ship inside the package;
:func:`bundled_scenarios` lists them.

Example
-------
>>> from clusterspace.scenario import load_scenario
>>> sc = load_scenario("paper-fig7")
>>> sc.cluster, sc.servo_rate_hz
('triangle3', 10.0)
"""

from __future__ import annotations

import itertools
import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from clusterspace.scenario.navigation import (
    FieldConfig,
    FieldSeekConfig,
    FieldSensorConfig,
    check_navigation,
)
from clusterspace.scenario.sections import (
    AvoidanceConfig,
    DynamicsConfig,
    EnvironmentConfig,
    FaultConfig,
    ForceControlConfig,
    FormationConfig,
    MembershipConfig,
    ObstacleConfig,
    ShapePolicyConfig,
    TemplatesConfig,
    dynamics_problems,
    expand_kind_gains,
    formation_problems,
)
from clusterspace.scenario.sections3d import (
    AttitudeConfig,
    BarometerConfig,
    HelixConfig,
    MovesConfig,
    TumbleConfig,
    desired_names,
    spatial_problems,
)

__all__ = [
    "Scenario",
    "ScenarioError",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
    "with_cluster",
]

_F = Annotated[float, Field(allow_inf_nan=False)]
Pair = Annotated[list[_F], Field(min_length=2, max_length=2)]
Triple = Annotated[list[_F], Field(min_length=3, max_length=3)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names every offending field."""


class _Strict(BaseModel):
    # extra="forbid": a misspelt key is an error, never silently ignored. strict: no "5" -> 5.0
    # coercion (TOML values are typed); ints are still accepted for floats ("duration = 120").
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


# ------------------------------------------------------------------------------- robots
class RobotsConfig(_Strict):
    """The robots: one model for all of them (the paper's Amigobots are identical)."""

    model: Literal["differential_drive", "holonomic", "multirotor", "blimp",
                   "rigid_body"] = "differential_drive"
    """Planar clusters: ``differential_drive``, ``holonomic``; 3-D clusters: ``multirotor``,
    ``blimp`` (4-DOF), ``rigid_body`` (6-DOF), whose fields not given here take the model's
    own defaults (:mod:`clusterspace.models.robots3d`)."""
    max_speed: PosFloat = 1.0
    """On-board speed limit, m/s."""
    max_turn_rate: PosFloat = 100.0
    """On-board turn-rate limit, deg/s."""
    max_accel: PosFloat = 1.0
    """Translational acceleration limit, m/s^2."""
    max_angular_accel: PosFloat = 300.0
    """Angular acceleration limit, deg/s^2."""
    velocity_time_constant: PosFloat = 0.2
    """Time constant of the on-board first-order velocity loop, s."""
    look_ahead: PosFloat = 0.5
    """Look-ahead distance of the differential-drive adapter, m."""
    internal_step: PosFloat = 0.005
    """Integration step of the simulated plant, s (finer than the servo period)."""
    max_climb_rate: PosFloat | None = None
    """3-D robots: bound on the climb rate, m/s (default: the model's)."""
    max_descent_rate: PosFloat | None = None
    """3-D robots: bound on the descent rate, m/s (default: the model's)."""


# ------------------------------------------------------------------------------ initial
class InitialConfig(_Strict):
    """Initial poses: either the cluster pose or every robot's pose (not both)."""

    cluster: dict[str, Finite] | None = None
    """Cluster variables by name (angles in degrees); missing relative orientations are 0."""
    poses: list[Annotated[list[_F], Field(min_length=3, max_length=6)]] | None = None
    """Per robot ``[x, y, heading]`` (m, m, deg); 3-D: ``[x, y, z, yaw]`` (4-DOF) or
    ``[x, y, z, roll, pitch, yaw]`` (6-DOF)."""
    formation: FormationConfig | None = None
    """With ``cluster``: the orientation and shape as a formation (sections.FormationConfig)."""
    placement_sigma_m: NonNegFloat = 0.0
    """How well the robots are put at these poses (planar robots): each simulated robot
    starts off its pose by a normal error of this standard deviation per axis, m, drawn
    from the run's seed (0: exactly on it)."""
    placement_sigma_deg: NonNegFloat = 0.0
    """The same for each robot's heading, deg."""

    @model_validator(mode="after")
    def _one_of(self) -> InitialConfig:
        if (self.cluster is None) == (self.poses is None):
            raise ValueError("give exactly one of 'cluster' or 'poses'")
        return self


# ------------------------------------------------------------------------------ sensors
def _check_window(v: list[float]) -> list[float]:
    if not v[0] < v[1]:
        raise ValueError(f"expected [start, end] with start before end, got {v}")
    return v


Outage = Annotated[Pair, AfterValidator(_check_window)]


class GPSConfig(_Strict):
    rate_hz: PosFloat = 5.0
    cep_m: NonNegFloat = 0.95
    """Circular error probable, m (sigma per axis = CEP / 1.1774)."""
    latency_s: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    """Probability that a fix is lost."""
    outages: list[Outage] = Field(default_factory=list)
    """Time windows ``[start, end]`` (s) in which every receiver is silent (a GPS outage)."""
    synchronized: bool = True
    """All receivers fix at the same instants (GPS receivers output on GPS-time epochs);
    ``false``: each robot's receiver has its own random phase."""
    correlated_sigma_m: NonNegFloat = 0.0
    """Per-axis standard deviation of the time-correlated error, m (0: white noise only, the
    paper's model; see docs/sensors.md)."""
    correlation_time_s: PosFloat = 120.0
    """Correlation time of that error, s (finite; a time far beyond the run's length gives a
    random offset held for the run)."""
    common_fraction: Annotated[float, Field(ge=0, le=1)] = 0.0
    """Share of the correlated error's variance common to every receiver, in [0, 1]."""
    hdop: PosFloat = 1.0
    """3-D clusters: horizontal dilution of precision."""
    vdop: PosFloat = 1.5
    """3-D clusters: vertical dilution of precision; the vertical sigma is
    ``sqrt(2) (vdop / hdop)`` times the horizontal per-axis one."""


class MagneticDisturbance(_Strict):
    """A local anomaly of the magnetic field: a robot at distance ``r`` from ``(x, y)`` reads
    ``peak_deg * exp(-r^2 / (2 radius_m^2))`` more."""

    x: Finite
    y: Finite
    radius_m: PosFloat
    peak_deg: Finite


class CompassConfig(_Strict):
    rate_hz: PosFloat = 10.0
    sigma_deg: NonNegFloat = 5.0
    """Standard deviation of the heading noise, deg (the paper's +-5 deg read as one sigma)."""
    bias_deg: Finite = 0.0
    """Constant offset of every reading, deg, added to the ENU yaw (counter-clockwise
    positive) whatever the scenario's ``heading_convention``; likewise the terms below."""
    hard_iron_deg: Pair = Field(default_factory=lambda: [0.0, 0.0])
    """Amplitudes ``[a1, b1]`` of the one-cycle deviation ``a1 cos(yaw) + b1 sin(yaw)``, deg,
    ``yaw`` the ENU yaw (hard iron)."""
    soft_iron_deg: Pair = Field(default_factory=lambda: [0.0, 0.0])
    """Amplitudes ``[a2, b2]`` of the two-cycle deviation ``a2 cos(2 yaw) + b2 sin(2 yaw)``,
    deg, ``yaw`` the ENU yaw (soft iron)."""
    disturbances: list[MagneticDisturbance] = Field(default_factory=list)
    """Local magnetic disturbances fixed in the world (steel, pipes, power lines)."""
    latency_s: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    outages: list[Outage] = Field(default_factory=list)
    """Time windows ``[start, end]`` (s) in which every compass is silent."""
    synchronized: bool = False
    """All compasses read at the same instants; ``false`` (default): free-running, each with
    its own random phase."""


class OdometryConfig(_Strict):
    rate_hz: PosFloat = 10.0
    speed_sigma: NonNegFloat = 0.02
    """Standard deviation of the measured speed, m/s."""
    turn_sigma_deg: NonNegFloat = 1.0
    """Standard deviation of the measured turn rate, deg/s."""
    scale: PosFloat = 1.0
    """Speed scale factor (wheel radius error); 1 = exact."""
    turn_bias_deg: Finite = 0.0
    """Constant turn-rate bias, deg/s, counter-clockwise positive whatever the
    ``heading_convention``."""
    turn_scale: PosFloat = 1.0
    """Turn-rate scale factor (wheel-base error); 1 = exact."""
    slip_sigma: NonNegFloat = 0.0
    """Standard deviation of wheel slip, a relative speed error (0.02: 2 %)."""
    slip_time_s: PosFloat = 2.0
    """Correlation time of the slip, s."""
    synchronized: bool = False
    """All robots' odometry read at the same instants."""


class SensorsConfig(_Strict):
    gps: GPSConfig | None = Field(default_factory=GPSConfig)
    compass: CompassConfig | None = Field(default_factory=CompassConfig)
    odometry: OdometryConfig | None = None
    field: FieldSensorConfig | None = None
    """A scalar-field sampler on every robot (clusterspace.scenario.navigation)."""
    barometer: BarometerConfig | None = None
    """3-D clusters: a barometric altimeter per robot."""
    attitude: AttitudeConfig | None = None
    """3-D clusters: an attitude sensor (AHRS) per robot (they need one)."""


# ---------------------------------------------------------------------------- estimator
class EstimatorConfig(_Strict):
    type: Literal["raw", "fused", "cluster"] = "raw"
    """``raw``: latest fix per robot, as the paper; ``fused``: an extended Kalman filter per
    robot of GPS, compass and odometry (or the commanded velocities); ``cluster``: one
    extended Kalman filter of the whole cluster vector, with its own process noise per kind
    of variable (:class:`clusterspace.models.ClusterEstimator`)."""
    timeout_s: PosFloat = 1.0
    """Default age limit, s, of a robot's last position fix and heading: past it the session
    commands zero velocity until they are fresh again ("no fresh input: robot 2: ..."). The
    ``raw`` estimator applies it to both; the ``fused`` one to the heading only, since it
    coasts through a GPS outage while ``max_position_sigma_m`` holds."""
    position_timeout_s: PosFloat | None = None
    """Age limit of a robot's last position fix, s. Default: ``timeout_s`` for ``raw``; none
    for ``fused`` (its position covariance decides)."""
    heading_timeout_s: PosFloat | None = None
    """Age limit of a robot's last heading (compass), s. Default: ``timeout_s``."""
    max_position_sigma_m: PosFloat | None = None
    """``fused`` only: bound on every robot's one-sigma position uncertainty, m (default 1 m);
    beyond it the session commands zero velocity until fixes bring it back."""
    formation_prior: bool = False
    """``cluster`` only: the robots were placed in the scenario's initial configuration
    (``[initial]``) to within ``params.formation_sigma_m`` (m, default 0.1) and
    ``params.formation_sigma_rad`` (radians, default 0.01745 = 1 deg), so its shape is a prior
    of the estimate. Set it only if that is true of your robots."""
    params: dict[str, Finite] = Field(default_factory=dict)
    """Tuning of the ``fused`` or ``cluster`` estimator, passed by name to
    :class:`clusterspace.models.FusedEstimator` (``q_xy``, ``q_yaw``, ``gate_sigma``,
    ``coast_sigma_v``, ...) or :class:`clusterspace.models.ClusterEstimator` (``q_position``,
    ``q_orientation``, ``q_relative``, ``q_shape``, ``odometry_timeout``)."""

    @model_validator(mode="after")
    def _known_params(self) -> EstimatorConfig:
        if self.formation_prior and self.type != "cluster":
            raise ValueError("formation_prior: only the 'cluster' estimator takes a formation "
                             "prior")
        if self.type != "fused" and self.max_position_sigma_m is not None:
            raise ValueError(
                "max_position_sigma_m: only the 'fused' estimator coasts on its position "
                "covariance; the 'raw' and 'cluster' ones are bounded by position_timeout_s"
            )
        if self.params:
            import inspect

            from clusterspace.models import ClusterEstimator, FusedEstimator

            own = {"max_position_sigma": "max_position_sigma_m",
                   "position_timeout": "position_timeout_s",
                   "heading_timeout": "heading_timeout_s"}
            if self.type == "raw":
                raise ValueError("params: the 'raw' estimator takes none (only 'fused' and "
                                 "'cluster' do)")
            cls = FusedEstimator if self.type == "fused" else ClusterEstimator
            known = (set(inspect.signature(cls).parameters) - {"n", "cluster", "formation"}
                     - set(own))
            if self.type == "fused":  # the 3-D filter's own (checked per cluster: sections3d)
                from clusterspace.models import FusedEstimator3D

                known |= set(inspect.signature(FusedEstimator3D).parameters) - {
                    "n", "dof", "robot", "horizontal_options"} - set(own)
            for k in sorted(set(self.params) & set(own)):
                raise ValueError(f"params.{k}: set estimator.{own[k]} instead")
            bad = sorted(set(self.params) - known)
            if bad:
                raise ValueError(f"params: unknown {bad}; expected some of {sorted(known)}")
        return self


# --------------------------------------------------------------------------- controller
class LimitsConfig(_Strict):
    robot_speed: PosFloat = 1.0
    """Bound on every robot's commanded translational speed, m/s."""
    robot_turn_rate: PosFloat | None = None
    """Bound on every robot's commanded turn rate, deg/s (None: unbounded)."""
    cluster: dict[str, PosFloat] = Field(default_factory=dict)
    """Bound on each cluster-space command by variable (m/s or deg/s)."""


class ControllerConfig(_Strict):
    law: Literal["P", "PD", "PID", "velocity", "jacobian_transpose", "partitioned"] = "P"
    """The velocity-level law (``P``, ``PD``, ``PID``; ``velocity``: the one the gains
    given make), or a force-level law on robots with ``[dynamics]``: ``jacobian_transpose``
    or ``partitioned`` (``controller.dynamic``; the gains then serve the velocity law that
    ``clusterspace compare`` runs beside them)."""
    feedforward: bool = True
    """Add the desired cluster velocity dC_des to the command (as ``ClusterController``;
    ``false`` is the paper's law)."""
    kp: dict[str, NonNegFloat] = Field(default_factory=dict)
    """Proportional gains by cluster variable, 1/s. Variables absent from every gain dict are
    uncontrolled (their cluster-space command is zero)."""
    kd: dict[str, NonNegFloat] = Field(default_factory=dict)
    ki: dict[str, NonNegFloat] = Field(default_factory=dict)
    i_limit: PosFloat | None = None
    """Bound on every integral term ``|ki I|`` (m/s or rad/s); None: unbounded."""
    d_filter_s: NonNegFloat = 0.0
    """Time constant of the low-pass filter on the derivative of the error, s."""
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    condition_limit: PosFloat = 1e3
    inverse: Literal["exact", "dls"] = "exact"
    jacobian_every: Annotated[int, Field(ge=1)] = 1
    """Re-evaluate J^-1 every this many servo ticks (dual rate, paper Sec. VIII-C)."""
    dynamic: ForceControlConfig = Field(default_factory=ForceControlConfig)
    """The force laws' settings (``clusterspace.scenario.sections``)."""

    @model_validator(mode="after")
    def _law_matches_gains(self) -> ControllerConfig:
        if self.law == "P" and (self.kd or self.ki):
            raise ValueError("law 'P' takes only kp; use 'PD' or 'PID' for kd/ki")
        if self.law == "PD" and self.ki:
            raise ValueError("law 'PD' takes no ki; use 'PID'")
        return self


# ------------------------------------------------------------------------------ desired
class StepConfig(_Strict):
    t: NonNegFloat
    """Time of the step change, s."""
    values: dict[str, Finite] = Field(default_factory=dict)
    """New setpoints by cluster variable (angles in degrees)."""
    formation: FormationConfig | None = None
    """New orientation and shape as a formation (sections.FormationConfig)."""


class RegulationConfig(_Strict):
    type: Literal["regulation"]
    values: dict[str, Finite] = Field(default_factory=dict)
    """Setpoints from t = 0 (angles in degrees); variables not named hold their initial value."""
    formation: FormationConfig | None = None
    """Orientation and shape from t = 0 as a formation (sections.FormationConfig)."""
    steps: list[StepConfig] = Field(default_factory=list)

    @field_validator("steps")
    @classmethod
    def _sorted(cls, v: list[StepConfig]) -> list[StepConfig]:
        if any(b.t <= a.t for a, b in itertools.pairwise(v)):
            raise ValueError("step times must increase")
        return v


class CircleConfig(_Strict):
    type: Literal["circle"]
    center: Pair = Field(default_factory=lambda: [0.0, 0.0])
    diameter: PosFloat = 10.0
    speed: PosFloat = 0.25
    """Speed of the cluster centroid along the circle, m/s."""
    direction: Literal["ccw", "cw"] = "ccw"
    """Direction of travel seen from above (independent of heading_convention)."""
    start_angle: Finite = 0.0
    """Where on the circle the centroid starts, deg counter-clockwise from east."""
    heading: Finite = 0.0
    """Cluster heading thc at t = 0, deg."""
    rotation_rate: Finite = 0.0
    """Rate of the cluster heading, deg/s (in heading_convention)."""
    shape: dict[str, Finite] = Field(default_factory=dict)
    """Fixed shape and relative orientations by variable (angles in degrees)."""


class WaypointsConfig(_Strict):
    type: Literal["waypoints"]
    points: list[Pair] = Field(min_length=2)
    """Centroid positions ``[xc, yc]`` (m) to pass through in order, on straight segments."""
    speed: PosFloat = 0.25
    """Speed of the centroid along the segments, m/s."""
    start_time: NonNegFloat = 0.0
    """When the centroid leaves the first point, s."""
    fixed: dict[str, Finite] = Field(default_factory=dict)
    """Values of the other variables (heading, shape; angles in degrees)."""


class TimeTableConfig(_Strict):
    type: Literal["timetable"]
    csv: str
    """CSV in :meth:`clusterspace.control.TimeTable.from_csv`'s format: a column ``t`` and one
    per cluster variable, angles in the scenario's ``heading_convention`` (in rad, or in degrees
    with a ``_deg`` suffix: ``thc_deg``); a relative path is taken from the scenario file's
    folder. Variables without a column keep their initial value."""
    interpolation: Literal["linear", "previous"] = "linear"


class RobotPathConfig(_Strict):
    """A desired motion given in robot space: every robot's pose at key times, straight lines
    (and the shorter turn) between them; before the first key time the first poses are held,
    after the last the last. Each parameterization re-expresses it: ``C_des = KIN(R_des)``,
    ``dC_des = J(R_des) dR_des`` (no feed-forward where J is undefined), so clusters of
    different variables are asked for the same robot motion."""

    type: Literal["robot_path"]
    times: list[NonNegFloat] = Field(min_length=2)
    """Key times, s, increasing."""
    poses: list[list[Triple]] = Field(min_length=2)
    """At each key time, one ``[x, y, heading]`` per robot (m, degrees in the scenario's
    ``heading_convention``)."""

    @model_validator(mode="after")
    def _keys_match(self) -> RobotPathConfig:
        if len(self.times) != len(self.poses):
            raise ValueError(f"poses: expected one list of poses per key time "
                             f"({len(self.times)}), got {len(self.poses)}")
        if any(b <= a for a, b in itertools.pairwise(self.times)):
            raise ValueError("times: key times must increase")
        if len({len(p) for p in self.poses}) != 1:
            raise ValueError("poses: expected the same number of robots at every key time")
        return self


Desired = Annotated[
    RobotPathConfig | RegulationConfig | CircleConfig | WaypointsConfig | TimeTableConfig
    | HelixConfig
    | TumbleConfig | MovesConfig | FieldSeekConfig,
    Field(discriminator="type"),
]


class ScoringConfig(_Strict):
    start: NonNegFloat = 0.0
    """Start of the scoring window, s."""
    end: PosFloat | None = None
    """End of the scoring window, s (None: the end of the run)."""
    settle_band: dict[str, PosFloat] = Field(default_factory=dict)
    """Band (m or deg) around a step's setpoint inside which a variable counts as settled;
    default 5% of the step size, at least 0.05 m or 2 deg."""


# ----------------------------------------------------------------------------- scenario
class Scenario(_Strict):
    """A validated scenario file (values in the file's units: SI, angles in degrees)."""

    name: str = "scenario"
    description: str = ""
    cluster: str
    """Built-in cluster name (``clusterspace info`` lists them)."""
    cluster_params: dict[str, int | list[Any]] = Field(default_factory=dict)
    """Parameters of a parameterised cluster: ``n`` for ``planar``; ``parts`` for
    ``composite``, its tree (``[[2, 2], [2, 2]]``, ``["triangle3", "triangle3"]``; see
    docs/composite.md)."""
    heading_convention: Literal["compass", "enu"]
    duration: PosFloat
    """Simulated time, s."""
    servo_rate_hz: PosFloat
    """Fixed rate of the control loop, Hz."""
    seed: Annotated[int, Field(ge=0)] = 0
    log_every: Annotated[int, Field(ge=1)] = 1
    """Write every this many servo ticks to ``timeseries.csv`` and ``log.mcap`` (large
    swarms: a row of 1000 robots is 13 000 columns); metrics and plots still see every tick."""
    robots: RobotsConfig = Field(default_factory=RobotsConfig)
    initial: InitialConfig
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    estimator: EstimatorConfig = Field(default_factory=EstimatorConfig)
    controller: ControllerConfig
    desired: Desired
    scoring: ScoringConfig = Field(default_factory=ScoringConfig)
    # the sections of clusterspace.scenario.sections: obstacles, avoidance, template switching
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    avoidance: AvoidanceConfig | None = None
    templates: TemplatesConfig | None = None
    shape_policy: ShapePolicyConfig | None = None
    # adaptive navigation (clusterspace.scenario.navigation): a scalar field in the world
    field: FieldConfig | None = None
    # robots as rigid bodies with force inputs, and the water and air around them
    dynamics: DynamicsConfig | None = None
    environment: EnvironmentConfig | None = None
    # robots leaving and joining the running cluster, and the plant faults that lose them
    membership: MembershipConfig | None = None
    faults: list[FaultConfig] = Field(default_factory=list)
    source: str | None = Field(default=None, exclude=True)
    """Where the file came from (set by :func:`load_scenario`)."""

    @field_validator("cluster")
    @classmethod
    def _known_cluster(cls, v: str) -> str:
        from clusterspace.kinematics import cluster_names

        if v not in cluster_names():
            raise ValueError(f"unknown cluster {v!r}; expected one of {list(cluster_names())}")
        return v

    @model_validator(mode="after")
    def _names_are_cluster_variables(self) -> Scenario:
        from clusterspace.kinematics import cluster as make_cluster

        try:
            cl = make_cluster(self.cluster, **self.cluster_params)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"cluster_params: {exc}") from exc
        names = set(cl.cluster_vars)
        problems: list[str] = spatial_problems(self, cl) if cl.p != 2 else []

        def check(where: str, keys: Any) -> None:
            for k in keys:
                if k not in names:
                    problems.append(
                        f"{where}.{k}: unknown cluster variable; {self.cluster} has "
                        f"{list(cl.cluster_vars)}"
                    )

        c = self.controller
        # a gain table may also name a kind of variable (sections.expand_kind_gains)
        for g in ("kp", "kd", "ki"):
            check(f"controller.{g}", expand_kind_gains(cl, getattr(c, g)))
        check("controller.limits.cluster", c.limits.cluster)
        check("scoring.settle_band", self.scoring.settle_band)
        # formations (sections.FormationConfig): the variables they set are not named
        ini = self.initial
        if ini.formation is not None and ini.cluster is None:
            problems.append("initial.formation: give the position in initial.cluster with it")
        found, formed = formation_problems("initial.formation", ini.formation, cl,
                                           ini.cluster or {}, "initial.cluster")
        problems += found
        if isinstance(self.desired, RegulationConfig):
            d = self.desired
            problems += formation_problems("desired.formation", d.formation, cl, d.values,
                                           "desired.values")[0]
            for i, s in enumerate(d.steps):
                problems += formation_problems(f"desired.steps.{i}.formation", s.formation, cl,
                                               s.values, f"desired.steps.{i}.values")[0]
        if self.initial.cluster is not None:
            check("initial.cluster", self.initial.cluster)
            shape = [v.name for v in cl.cluster_variables
                     if v.kind != "relative" and v.name not in formed]
            missing = [k for k in shape if k not in self.initial.cluster]
            if missing:
                problems.append(f"initial.cluster: missing {missing}")
        if self.initial.poses is not None and len(self.initial.poses) != cl.n:
            problems.append(
                f"initial.poses: expected {cl.n} poses for {self.cluster}, "
                f"got {len(self.initial.poses)}"
            )
        d = self.desired
        if isinstance(d, RegulationConfig):
            check("desired.values", d.values)
            for i, s in enumerate(d.steps):
                check(f"desired.steps.{i}.values", s.values)
        elif isinstance(d, CircleConfig):
            check("desired.shape", d.shape)
        elif isinstance(d, WaypointsConfig):
            check("desired.fixed", d.fixed)
        elif isinstance(d, FieldSeekConfig):
            check("desired.values", d.values)
        problems.extend(check_navigation(self))
        for where, keys in desired_names(d):
            check(where, keys)
        if cl.p == 2 and isinstance(d, HelixConfig | TumbleConfig):
            problems.append(f"desired.type: {d.type!r} needs a 3-D cluster")
        if cl.p == 2 and (self.robots.model not in ("differential_drive", "holonomic")):
            problems.append(f"robots.model: {self.robots.model!r} robots fly 3-D clusters; "
                            f"{self.cluster!r} is planar")
        if cl.p == 2 and self.initial.poses is not None and any(
                len(p) != 3 for p in self.initial.poses):
            problems.append("initial.poses: expected [x, y, heading] per robot")
        if cl.p == 2 and self.estimator.type == "fused" and self.estimator.params:
            import inspect

            from clusterspace.models import FusedEstimator

            bad = sorted(set(self.estimator.params)
                         - set(inspect.signature(FusedEstimator).parameters))
            if bad:
                problems.append(f"estimator.params: {bad} are the 3-D fused estimator's; "
                                f"{self.cluster!r} is planar")
        if not (c.kp or c.kd or c.ki):
            problems.append("controller: no gains; name at least one variable in kp")
        if self.scoring.start >= self.duration:
            problems.append(
                f"scoring.start: {self.scoring.start} s is not before duration {self.duration} s"
            )
        if self.scoring.end is not None and self.scoring.end <= self.scoring.start:
            problems.append("scoring.end: must be after scoring.start")
        if self.robots.internal_step > 1.0 / self.servo_rate_hz:
            problems.append(
                "robots.internal_step: must not exceed the servo period "
                f"{1.0 / self.servo_rate_hz:g} s"
            )
        if self.sensors.gps is None:
            problems.append("sensors.gps: every estimator needs position fixes")
        if self.sensors.compass is None and self.estimator.type == "raw" and cl.p == 2:
            problems.append("sensors.compass: the raw estimator needs compass headings")
        if self.robots.model == "differential_drive":
            rel = {v.name for v in cl.cluster_variables if v.kind == "relative"}
            for g in ("kp", "kd", "ki"):
                for k in expand_kind_gains(cl, getattr(c, g)):
                    if k in rel:
                        problems.append(
                            f"controller.{g}.{k}: differential-drive robots cannot hold "
                            "relative orientations (their heading follows their motion); "
                            "leave it uncontrolled"
                        )
        if isinstance(d, RobotPathConfig) and len(d.poses[0]) != cl.n:
            problems.append(f"desired.poses: expected {cl.n} poses per key time for "
                            f"{self.cluster}, got {len(d.poses[0])}")
        if isinstance(d, RobotPathConfig) and cl.p != 2:
            problems.append("desired.type: 'robot_path' is for planar clusters")
        if getattr(cl, "redundant", False):
            problems += self._redundant_problems(cl)
        problems += dynamics_problems(self, tuple(cl.cluster_vars))
        problems += self._membership_problems(cl)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _redundant_problems(self, cl: Any) -> list[str]:
        """What a scenario on a redundant cluster (more cluster variables than DOF,
        docs/redundant-shapes.md) may not use: the parts sized for a square J."""
        problems = []
        if not isinstance(self.desired, RobotPathConfig):
            problems.append(f"desired.type: a redundant cluster ({self.cluster}) takes "
                            f"'robot_path' (robot poses at key times), got "
                            f"{self.desired.type!r}")
        if self.initial.poses is None:
            problems.append(f"initial.poses: a redundant cluster ({self.cluster}) starts from "
                            "robot poses; initial.cluster is not supported")
        unsupported = {"membership": self.membership, "faults": self.faults,
                       "dynamics": self.dynamics, "templates": self.templates,
                       "avoidance": self.avoidance, "shape_policy": self.shape_policy,
                       "field": self.field, "obstacles": self.obstacles}
        for name, section in unsupported.items():
            if section:
                problems.append(f"{name}: not supported with a redundant cluster "
                                f"({self.cluster})")
        return problems

    def _membership_problems(self, cl: Any) -> list[str]:
        """What is wrong with the ``membership`` and ``faults`` sections for cluster ``cl``."""
        problems = []
        robots = [(f"faults.{i}.robot", f.robot) for i, f in enumerate(self.faults)]
        m = self.membership
        if m is not None:
            robots += [(f"membership.events.{i}.robot", e.robot)
                       for i, e in enumerate(m.events)]
            robots += [(f"membership.members.{i}", r) for i, r in enumerate(m.members or [])]
            if m.members is not None and len(set(m.members)) != len(m.members):
                problems.append("membership.members: a robot appears twice")
            if m.members is not None and len(m.members) < 2:
                problems.append("membership.members: a cluster needs at least 2 robots")
            if self.templates is not None:
                problems.append("membership: not with templates (a template switch and a "
                                "membership change would each re-express the cluster)")
        for where, r in robots:
            if r > cl.n:
                problems.append(f"{where}: robot {r} does not exist; {self.cluster} has "
                                f"{cl.n} robots (numbered from 1)")
        return problems

    @property
    def controlled(self) -> tuple[str, ...]:
        """Controlled variables (named in any gain dict), in cluster-vector order."""
        from clusterspace.kinematics import cluster as make_cluster

        cl = make_cluster(self.cluster, **self.cluster_params)
        named = {k for g in (self.controller.kp, self.controller.kd, self.controller.ki)
                 for k in expand_kind_gains(cl, g)}
        return tuple(v for v in cl.cluster_vars if v in named)

    @property
    def servo_period(self) -> float:
        return 1.0 / self.servo_rate_hz

    @property
    def n_ticks(self) -> int:
        """Number of servo ticks in the run."""
        return math.floor(self.duration * self.servo_rate_hz + 1e-9)


# ------------------------------------------------------------------------------ loading
def _format_error(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
        # Discriminated unions insert the tag into the location: keep it readable.
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{loc}: {msg}" if loc else msg)
    return f"scenario {source}: " + "; ".join(lines)


def parse_scenario(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario given as a dict (as read from TOML).

    Raises
    ------
    ScenarioError
        Naming every offending field.
    """
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_error(exc, source)) from None
    return sc.model_copy(update={"source": source})


def with_cluster(sc: Scenario, cluster: str) -> Scenario:
    """``sc`` on another parameterization of the same robots (``cluster``: a cluster name),
    validated again: a section that does not fit the new cluster's variables is refused by
    name. ``clusterspace run --cluster`` and the passage comparison use it.

    Raises
    ------
    ScenarioError
        Naming every offending field.
    """
    if cluster == sc.cluster:
        return sc
    data = sc.model_dump()
    data["cluster"] = cluster
    return parse_scenario(data, f"{sc.source or sc.name} (cluster = {cluster!r})")


def _bundled_folder() -> Any:
    """The folder of the bundled scenario files."""
    return resources.files("clusterspace.scenario") / "scenarios"


def bundled_scenarios() -> tuple[str, ...]:
    """Names of the scenarios shipped inside the package."""
    root = _bundled_folder()
    return tuple(sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml")))


def load_scenario(spec: str | Path) -> Scenario:
    """Load and validate a scenario: a bundled name (``"paper-fig7"``) or a TOML file path.

    Raises
    ------
    ScenarioError
        If the file is missing, is not TOML, or fails validation (naming the field).
    """
    spec_s = str(spec)
    path = Path(spec_s)
    bundled = bundled_scenarios()
    # A bundled name always means the bundled scenario (a local folder or results folder named
    # like one must not hide it), unless the argument is clearly a path.
    as_path = (isinstance(spec, Path) or os.sep in spec_s or "/" in spec_s
               or (spec_s.endswith(".toml") and path.is_file())
               or (spec_s not in bundled and (path.exists() or spec_s.endswith(".toml"))))
    if not as_path:
        if spec_s not in bundled:
            raise ScenarioError(
                f"scenario: {spec_s!r} is neither a scenario file nor a bundled scenario; "
                f"bundled: {', '.join(bundled)}"
            )
        text = (_bundled_folder() / f"{spec_s}.toml").read_text()
        source = spec_s
        base = Path(str(_bundled_folder()))  # a bundled timetable's CSV lies beside it
    else:
        if path.is_dir():
            raise ScenarioError(f"scenario {spec_s!r}: is a directory, not a scenario file "
                                f"(bundled scenarios: {', '.join(bundled)})")
        if not path.is_file():
            raise ScenarioError(f"scenario {spec_s!r}: no such file")
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"scenario {spec_s!r}: not a TOML text file (not UTF-8 at "
                                f"byte {exc.start})") from None
        except OSError as exc:
            raise ScenarioError(f"scenario {spec_s!r}: cannot read it "
                                f"({exc.strerror or exc})") from None
        source = str(path)
        base = path.resolve().parent
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {source}: not valid TOML: {exc}") from None
    sc = parse_scenario(data, source)
    if isinstance(sc.desired, TimeTableConfig) and base is not None:
        csv = Path(sc.desired.csv)
        if not csv.is_absolute():
            sc = sc.model_copy(
                update={"desired": sc.desired.model_copy(update={"csv": str(base / csv)})}
            )
    return sc
